<edges>
  <edge id="W_J" from="W" to="J" numLanes="1" speed="13.89" priority="2"/>
  <edge id="J_W" from="J" to="W" numLanes="1" speed="13.89" priority="2"/>
  <edge id="E_J" from="E" to="J" numLanes="1" speed="13.89" priority="2"/>
  <edge id="J_E" from="J" to="E" numLanes="1" speed="13.89" priority="2"/>
  <edge id="S_J" from="S" to="J" numLanes="1" speed="13.89" priority="1"/>
  <edge id="J_S" from="J" to="S" numLanes="1" speed="13.89" priority="1"/>
</edges>
