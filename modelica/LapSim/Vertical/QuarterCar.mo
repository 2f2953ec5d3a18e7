within LapSim.Vertical;
model QuarterCar "Two-DOF quarter car driven by the road velocity (textbook Eqs. 4.61-4.63)"
  parameter LapSim.Types.Mass m_s(min = 0) "Sprung mass";
  parameter LapSim.Types.Mass m_us(min = 0) "Unsprung mass (wheel, tyre, axle)";
  parameter Real k_s(unit = "N/m", min = 0) "Suspension stiffness";
  parameter Real c_s(unit = "N.s/m", min = 0) "Suspension damping";
  parameter Real k_us(unit = "N/m", min = 0) "Tyre stiffness";
  parameter Real c_us(unit = "N.s/m", min = 0) = 0 "Tyre damping";
  input LapSim.Types.Velocity road_velocity "Vertical velocity of the road under the tyre, dz_0/dt";
  input LapSim.Types.Force control_force "Active suspension force f, pushing the masses apart (0: passive)";
  LapSim.Types.Length tyre_deflection(start = 0, fixed = true) "x1 = z_us - z_0";
  LapSim.Types.Velocity unsprung_velocity(start = 0, fixed = true) "x2 = dz_us/dt";
  LapSim.Types.Length suspension_stroke(start = 0, fixed = true) "x3 = z_s - z_us";
  LapSim.Types.Velocity sprung_velocity(start = 0, fixed = true) "x4 = dz_s/dt";
  LapSim.Types.Acceleration sprung_acceleration "d2z_s/dt2";
  LapSim.Types.Force suspension_force "Spring and damper force on the sprung mass, upward positive";
equation
  der(tyre_deflection) = unsprung_velocity - road_velocity;
  der(suspension_stroke) = sprung_velocity - unsprung_velocity;
  suspension_force = -k_s * suspension_stroke - c_s * (sprung_velocity - unsprung_velocity);
  m_s * der(sprung_velocity) = suspension_force - control_force;
  m_us * der(unsprung_velocity) = -suspension_force - c_us * (unsprung_velocity - road_velocity)
    - k_us * tyre_deflection + control_force;
  sprung_acceleration = der(sprung_velocity);
  annotation(Documentation(info="<html>
<pre>  m_s z_s'' + c_s (z_s' - z_us') + k_s (z_s - z_us) = -f                                   (4.61)
  m_us z_us'' + c_s (z_us' - z_s') + k_s (z_us - z_s) + c_us (z_us' - z_0') + k_us (z_us - z_0) = f   (4.62)</pre>
<p>with the states of Eq. 4.63: x1 = z_us - z_0 (tyre deflection), x2 = z_us', x3 = z_s - z_us
(suspension stroke), x4 = z_s'. The road enters only as its velocity z_0', which is what the
book drives it with (white noise of intensity 2 pi A u0). With rho = m_s/m_us,
w1 = sqrt(k_us/m_us), w2 = sqrt(k_s/m_s), zeta1 = c_us/(2 m_us w1), zeta2 = c_s/(2 m_s w2) the
matrices are those of Eq. 4.64.</p>
</html>"));
end QuarterCar;
