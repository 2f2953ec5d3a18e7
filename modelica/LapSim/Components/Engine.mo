within LapSim.Components;
model Engine "Full-load torque from a table of engine speed, scaled by throttle, with engine braking and a rev limiter"
  parameter Integer n_table = 16 "Number of points in the full-load table";
  parameter Real speed_table[n_table](each unit = "rad/s") "Engine speeds of the full-load table, strictly increasing";
  parameter Real torque_table[n_table](each unit = "N.m") "Full-load torque at the table speeds";
  parameter LapSim.Types.AngularVelocity speed_limit "Engine speed at which the fuel is cut";
  parameter LapSim.Types.AngularVelocity limiter_band = 5 "Speed band below speed_limit over which the limiter ramps the torque to zero";
  parameter LapSim.Types.Torque braking_torque = 0 "Drag torque at speed_limit with the throttle closed, proportional to engine speed";
  parameter LapSim.Types.Ratio torque_factor = 1 "Factor on the full-load torque table (1: the table as given)";
  input LapSim.Types.Ratio throttle_position "Throttle position, 0 closed .. 1 wide open";
  LapSim.Interfaces.RotationalPort crankshaft "Engine output shaft";
  LapSim.Types.AngularVelocity engine_speed "Crankshaft speed";
  LapSim.Types.Torque torque "Net torque delivered to the crankshaft";
  LapSim.Types.Torque full_load_torque "Full-load torque at the current speed";
  LapSim.Types.Ratio throttle_clamped "Throttle limited to 0..1";
  LapSim.Types.Ratio limiter "Rev limiter factor, 1 below the band, 0 at speed_limit";
equation
  engine_speed = crankshaft.w;
  throttle_clamped = max(0, min(1, throttle_position));
  full_load_torque = LapSim.Functions.interpolate(engine_speed, speed_table, torque_table);
  limiter = max(0, min(1, (speed_limit - engine_speed) / limiter_band));
  torque = throttle_clamped * torque_factor * full_load_torque * limiter - (1 - throttle_clamped) * braking_torque * engine_speed / speed_limit;
  crankshaft.tau = -torque;
  annotation(Documentation(info="<html><p>Full-load torque table scaled by throttle theta, engine braking with the throttle closed, and a rev limiter ramp over limiter_band below speed_limit: <pre>tau = theta k T_full(w) l(w) - (1 - theta) T_brake w / w_limit
l(w) = clamp((w_limit - w) / limiter_band, 0, 1)</pre></p></html>"));
end Engine;
