within LapSim.Vehicles;
partial model PartialCar "Powertrain, chassis and brake with the lapsim FMU interface; resistances are added by the variants"
  // Tunable parameters; their names are the FMU interface contract (see README).
  // Component parameters and inputs are named differently from these on purpose: pymoca 0.12
  // resolves a modifier such as engine(rev_limit = rev_limit) inside the component, binding it
  // to itself.
  parameter LapSim.Types.Mass mass = 1150 "Vehicle mass with driver";
  parameter LapSim.Types.Ratio drag_coefficient = 0.40 "Aerodynamic drag coefficient Cd";
  parameter LapSim.Types.Area frontal_area = 2.0 "Frontal area A";
  parameter LapSim.Types.Density air_density = 1.2 "Air density rho";
  parameter LapSim.Types.Efficiency driveline_efficiency = 0.80 "Driveline efficiency eta";
  parameter LapSim.Types.Ratio rolling_resistance_u0 = 0.015 "Rolling resistance coefficient u0";
  parameter LapSim.Types.RollingCoefficientQuadratic rolling_resistance_u1 = 7e-6 "Rolling resistance coefficient u1";
  parameter LapSim.Types.Length wheel_radius = 0.30 "Effective rolling radius R_R";
  parameter LapSim.Types.Ratio final_drive_ratio = 4.2 "Final drive ratio";
  parameter Real gear_ratio[6](each unit = "1") = {3.00, 2.10, 1.62, 1.30, 1.08, 0.92} "Gearbox ratios of gears 1..6";
  parameter Real engine_speed_table[16](each unit = "rad/s") = {104.7198, 157.0796, 209.4395, 261.7994,
    314.1593, 366.5191, 418.8790, 471.2389, 523.5988, 575.9587, 628.3185, 680.6784, 733.0383, 785.3982,
    837.7580, 890.1179} "Engine speeds of the full-load torque table";
  parameter Real engine_torque_table[16](each unit = "N.m") = {140, 160, 175, 188, 200, 210, 218, 225, 230,
    228, 222, 212, 198, 180, 150, 110} "Full-load engine torque at the table speeds";
  parameter LapSim.Types.AngularVelocity rev_limit = 785.3982 "Rev limit (7500 rpm)";
  parameter LapSim.Types.Torque engine_braking_torque = 0 "Engine drag torque at rev_limit with the throttle closed";
  parameter LapSim.Types.AngularVelocity rev_limiter_band = 5 "Speed band below rev_limit over which the limiter ramps the torque to zero";
  parameter LapSim.Types.Acceleration gravity = 9.81 "Gravitational acceleration";

  input LapSim.Types.Ratio throttle "Throttle position 0..1";
  input LapSim.Types.Force brake_force "Brake force at the tyres";
  input LapSim.Types.GearIndex gear "Engaged gear, 0 neutral, 1..6";

  output LapSim.Types.Velocity v(start = 0, fixed = true) "Forward speed (state)";
  output LapSim.Types.Length s(start = 0, fixed = true) "Distance travelled (state)";
  output LapSim.Types.Acceleration a_x "Forward acceleration";
  output LapSim.Types.AngularVelocity engine_speed "Engine speed";
  output LapSim.Types.Torque engine_torque "Net engine torque";
  output LapSim.Types.Force traction_force "Thrust at the tyres F_e";
  output LapSim.Types.Force drag_force "Aerodynamic drag F_d";
  output LapSim.Types.Force rolling_force "Rolling resistance F_r";

  LapSim.Components.Gearbox gearbox(ratios = gear_ratio, engaged_gear = gear);
  LapSim.Components.IdealGear final_drive(ratio = final_drive_ratio);
  LapSim.Components.DrivelineEfficiency driveline(efficiency = driveline_efficiency);
  LapSim.Components.Wheel wheel(radius = wheel_radius);
  LapSim.Components.PointMass body(m = mass);
  LapSim.Components.Brake brake(commanded_force = brake_force);
equation
  connect(gearbox.port_b, final_drive.port_a);
  connect(final_drive.port_b, driveline.port_a);
  connect(driveline.port_b, wheel.axle);
  connect(wheel.contact, body.port);
  connect(brake.port, body.port);
  v = body.v;
  s = body.s;
  a_x = body.a;
  traction_force = wheel.thrust;
  annotation(Documentation(info="<html><p>Powertrain, chassis and brake of the point-mass car. Inputs throttle, brake_force and gear come from a driver controller outside the FMU; discrete decisions stay out of the model. The chassis obeys <pre>m dv/dt = F_e - F_resistances - F_b,  ds/dt = v</pre></p></html>"));
end PartialCar;
