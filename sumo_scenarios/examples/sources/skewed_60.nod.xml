<nodes>
  <node id="W" x="-150" y="0" type="dead_end"/>
  <node id="E" x="100" y="0" type="dead_end"/>
  <node id="SW" x="-75" y="-129.904" type="dead_end"/>
  <node id="NE" x="50" y="86.603" type="dead_end"/>
  <node id="J" x="0" y="0" type="priority"/>
</nodes>
