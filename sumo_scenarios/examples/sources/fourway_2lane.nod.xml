<nodes>
  <node id="W" x="-150" y="0" type="dead_end"/>
  <node id="E" x="150" y="0" type="dead_end"/>
  <node id="S" x="0" y="-150" type="dead_end"/>
  <node id="N" x="0" y="150" type="dead_end"/>
  <node id="J" x="0" y="0" type="traffic_light"/>
</nodes>
