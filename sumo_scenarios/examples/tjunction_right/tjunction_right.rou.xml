<routes>
  <vType id="car" length="4.0" width="2.0" minGap="0.0" maxSpeed="60" accel="50" decel="50" emergencyDecel="50" sigma="0" guiShape="evehicle"/>
  <route id="ego_route" edges="S_J J_E"/>
  <route id="x0_route" edges="W_J J_E"/>
</routes>
