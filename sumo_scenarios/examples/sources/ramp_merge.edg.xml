<edges>
  <edge id="W_M" from="W" to="M" numLanes="1" speed="22.22" priority="2"/>
  <edge id="R_M" from="R" to="M" numLanes="1" speed="16.67" priority="1"/>
  <edge id="M_E" from="M" to="E" numLanes="1" speed="22.22" priority="2"/>
</edges>
