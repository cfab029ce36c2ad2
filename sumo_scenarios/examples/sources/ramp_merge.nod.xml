<nodes>
  <node id="W" x="-300" y="0" type="dead_end"/>
  <node id="R" x="-150" y="-50" type="dead_end"/>
  <node id="M" x="0" y="0" type="priority"/>
  <node id="E" x="300" y="0" type="dead_end"/>
</nodes>
