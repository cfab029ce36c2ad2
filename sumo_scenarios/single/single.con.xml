<connections>
  <connection from="ego_0" to="ego_1"/>
  <connection from="x0_in" to="x0_out"/>
</connections>
