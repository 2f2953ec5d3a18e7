within LapSim.Vehicles;
model ExtendedCar "Point-mass car with the diagnosis effects; every effect is off at its default value"
  extends LapSim.Vehicles.PartialCar;
  parameter LapSim.Types.Area lift_coefficient_area = 0 "Downforce: ClA (effect downforce)";
  parameter Real cornering_compliance(unit = "rad/N") = 0 "1/C_alpha, total cornering stiffness inverted (effect cornering_drag)";
  parameter Real engine_inertia(unit = "kg.m2") = 0 "Crankshaft-side rotating inertia (effect rotating_inertia)";
  parameter Real wheel_inertia(unit = "kg.m2") = 0 "Wheel and axle inertia (effect rotating_inertia)";
  parameter LapSim.Types.Velocity wind_speed = 0 "Wind speed over ground (effect wind)";
  parameter Real wind_direction(unit = "rad") = 0 "Direction the wind blows from (effect wind)";
  parameter LapSim.Types.Ratio torque_scale = 1 "Factor on the full-load torque (effect power_loss)";

  input Real curvature(unit = "1/m") "Path curvature at the car, from the driver's track";
  input Real road_grade(unit = "rad") "Road grade angle at the car, positive uphill";
  input Real heading(unit = "rad") "Direction of travel, for the wind";

  output LapSim.Types.Force downforce "Aerodynamic downforce";
  output LapSim.Types.Force cornering_force "Cornering drag";
  output LapSim.Types.Force grade_force "Grade resistance";

  LapSim.Components.Engine engine(n_table = 16, speed_table = engine_speed_table,
    torque_table = engine_torque_table, speed_limit = rev_limit, braking_torque = engine_braking_torque,
    limiter_band = rev_limiter_band, torque_factor = torque_scale, throttle_position = throttle);
  LapSim.Components.AerodynamicLoad aero(rho = air_density, cd = drag_coefficient, area = frontal_area,
    cl_area = lift_coefficient_area, wind = wind_speed, wind_from = wind_direction,
    travel_heading = heading);
  LapSim.Components.LoadedRollingResistance rolling(m = mass, g = gravity, u0 = rolling_resistance_u0,
    u1 = rolling_resistance_u1, downforce = aero.downforce, grade = road_grade);
  LapSim.Components.CorneringDrag cornering(m = mass, compliance = cornering_compliance,
    path_curvature = curvature);
  LapSim.Components.GradeResistance slope(m = mass, g = gravity, grade = road_grade);
  LapSim.Components.EquivalentInertia rotating(crankshaft_inertia = engine_inertia, wheels_inertia = wheel_inertia,
    radius = wheel_radius, overall_ratio = gearbox.ratio * final_drive_ratio, acceleration = body.a);
equation
  connect(engine.crankshaft, gearbox.port_a);
  connect(aero.port, body.port);
  connect(rolling.port, body.port);
  connect(cornering.port, body.port);
  connect(slope.port, body.port);
  connect(rotating.port, body.port);
  engine_speed = engine.engine_speed;
  engine_torque = engine.torque;
  drag_force = aero.f_resist;
  rolling_force = rolling.f_resist;
  downforce = aero.downforce;
  cornering_force = cornering.f_resist;
  grade_force = slope.f_resist;
  annotation(experiment(StartTime = 0, StopTime = 60, Tolerance = 1e-6, Interval = 0.05),
    Documentation(info="<html><p>The point-mass car with the diagnosis effects, each off at its default: <pre>(m + m_eq) dv/dt = F_e - F_d(v_air) - F_r(F_z) - F_c - F_g - F_b</pre> downforce loads the tyres, wind changes the airspeed, the cornering drag and the grade resist, rotating inertia adds mass.</p></html>"));
end ExtendedCar;
