<edges>
  <edge id="W_J" from="W" to="J" numLanes="1" speed="13.89" priority="1"/>
  <edge id="J_E" from="J" to="E" numLanes="1" speed="13.89" priority="1"/>
  <edge id="SW_J" from="SW" to="J" numLanes="1" speed="13.89" priority="2"/>
  <edge id="J_NE" from="J" to="NE" numLanes="1" speed="13.89" priority="2"/>
</edges>
