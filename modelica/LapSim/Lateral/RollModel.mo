within LapSim.Lateral;
model RollModel "Three-DOF linear handling model: sideslip, yaw and the roll of the sprung mass (textbook Eq. 4.56)"
  parameter LapSim.Types.Mass m_R(min = 0) "Rolling (sprung) mass";
  parameter LapSim.Types.Mass m_NR(min = 0) "Non-rolling (unsprung) mass";
  parameter Real Ixx_R(unit = "kg.m2", min = 0) "Roll inertia of the rolling mass about its centre of gravity";
  parameter Real Ixz_R(unit = "kg.m2") "Product of inertia of the rolling mass";
  parameter Real Izz_R(unit = "kg.m2", min = 0) "Yaw inertia of the rolling mass";
  parameter Real Izz_NR(unit = "kg.m2", min = 0) "Yaw inertia of the non-rolling mass";
  parameter LapSim.Types.Length a(min = 0) "Distance from the combined centre of gravity to the front axle";
  parameter LapSim.Types.Length b(min = 0) "Distance from the combined centre of gravity to the rear axle";
  parameter LapSim.Types.Length c "Distance along x from the z axis to the centre of gravity of the rolling mass";
  parameter LapSim.Types.Length e "Distance along x from the z axis to the centre of gravity of the non-rolling mass";
  parameter LapSim.Types.Length h "Height of the rolling mass's centre of gravity above the roll axis";
  parameter Real theta_R(unit = "rad") "Inclination of the roll axis, downward from the horizontal";
  parameter Real C_f(unit = "N/rad", min = 0) "Cornering stiffness of the front axle";
  parameter Real C_r(unit = "N/rad", min = 0) "Cornering stiffness of the rear axle";
  parameter Real C_gamma_f(unit = "N/rad", min = 0) "Camber-thrust stiffness of the front axle";
  parameter LapSim.Types.Ratio camber_per_roll "Front camber change per roll angle, d gamma_f / d phi";
  parameter LapSim.Types.Ratio roll_steer_rear "Rear roll steer per roll angle, d delta_r / d phi";
  parameter Real k_R(unit = "N.m/rad", min = 0) "Roll stiffness";
  parameter Real c_R(unit = "N.m.s/rad", min = 0) "Roll damping";
  parameter LapSim.Types.Velocity u0(min = 0) "Constant forward speed";
  parameter LapSim.Types.Acceleration g(min = 0) = 9.81 "Gravitational acceleration";
  // Combined inertias and stability derivatives of the book (definitions under Eq. 4.56).
  final parameter LapSim.Types.Mass m = m_R + m_NR "Total mass";
  final parameter Real Ix(unit = "kg.m2") = Ixx_R + m_R * h ^ 2 - 2 * theta_R * Ixz_R + theta_R ^ 2 * Izz_R "Roll inertia about the roll axis";
  final parameter Real Ixz(unit = "kg.m2") = m_R * h * c - Ixz_R + theta_R * Izz_R "Roll-yaw product of inertia";
  final parameter Real Iz(unit = "kg.m2") = Izz_R + Izz_NR + m_R * c ^ 2 + m_NR * e ^ 2 "Yaw inertia";
  final parameter Real Y_beta(unit = "N/rad") = -(C_f + C_r) "Side force per sideslip";
  final parameter Real Y_r(unit = "N.s/rad") = (b * C_r - a * C_f) / u0 "Side force per yaw rate";
  final parameter Real Y_phi(unit = "N/rad") = C_r * roll_steer_rear + C_gamma_f * camber_per_roll "Side force per roll angle";
  final parameter Real Y_delta(unit = "N/rad") = C_f "Side force per steer angle";
  final parameter Real N_beta(unit = "N.m/rad") = b * C_r - a * C_f "Yaw moment per sideslip";
  final parameter Real N_r(unit = "N.m.s/rad") = -(a ^ 2 * C_f + b ^ 2 * C_r) / u0 "Yaw moment per yaw rate";
  final parameter Real N_phi(unit = "N.m/rad") = a * C_gamma_f * camber_per_roll - b * C_r * roll_steer_rear "Yaw moment per roll angle";
  final parameter Real N_delta(unit = "N.m/rad") = a * C_f "Yaw moment per steer angle";
  final parameter Real L_p(unit = "N.m.s/rad") = -c_R "Roll moment per roll rate";
  final parameter Real L_phi(unit = "N.m/rad") = m_R * g * h - k_R "Roll moment per roll angle";
  input Real steering(unit = "rad") "Front-wheel steer angle delta";
  Real beta(unit = "rad", start = 0, fixed = true) "Sideslip angle";
  LapSim.Types.AngularVelocity r(start = 0, fixed = true) "Yaw rate";
  LapSim.Types.AngularVelocity p(start = 0, fixed = true) "Roll rate";
  Real phi(unit = "rad", start = 0, fixed = true) "Roll angle";
  LapSim.Types.Velocity v "Lateral velocity u0 beta";
  LapSim.Types.Acceleration a_y "Lateral acceleration u0 (dbeta/dt + r) + (m_R h/m) dp/dt";
equation
  m * u0 * der(beta) + m_R * h * der(p) - Y_beta * beta + (m * u0 - Y_r) * r - Y_phi * phi = Y_delta * steering;
  Iz * der(r) + Ixz * der(p) - N_beta * beta - N_r * r - N_phi * phi = N_delta * steering;
  m_R * h * u0 * der(beta) + Ixz * der(r) + Ix * der(p) + m_R * h * u0 * r - L_p * p - L_phi * phi = 0;
  der(phi) = p;
  v = u0 * beta;
  a_y = u0 * (der(beta) + r) + m_R * h / m * der(p);
  annotation(Documentation(info="<html>
<p>E dx/dt + F x = G delta with x = [beta, r, p, phi] (Eq. 4.56):</p>
<pre>  [m u0     0    m_R h  0] d [beta]   [-Y_beta  m u0 - Y_r   0    -Y_phi] [beta]   [Y_delta]
  [0        Iz   Ixz    0] - [r   ] + [-N_beta  -N_r         0    -N_phi] [r   ] = [N_delta] delta
  [m_R h u0 Ixz  Ix     0] dt[p   ]   [0        m_R h u0    -L_p  -L_phi] [p   ]   [0      ]
  [0        0    0      1]   [phi ]   [0        0           -1     0    ] [phi ]   [0      ]</pre>
<p>with m = m_R + m_NR, I_x = I_xx,R + m_R h^2 - 2 theta_R I_xz,R + theta_R^2 I_zz,R,
I_xz = m_R h c - I_xz,R + theta_R I_zz,R, I_z = I_zz,R + I_zz,NR + m_R c^2 + m_NR e^2 and the
stability derivatives Y_beta = -(C_f + C_r), Y_r = (b C_r - a C_f)/u0,
Y_phi = C_r d delta_r/d phi + C_gamma_f d gamma_f/d phi, Y_delta = C_f, N_beta = b C_r - a C_f,
N_r = -(a^2 C_f + b^2 C_r)/u0, N_phi = a C_gamma_f d gamma_f/d phi - b C_r d delta_r/d phi,
N_delta = a C_f, L_p = -c_R, L_phi = m_R g h - k_R. The roll dependence of I_z is neglected,
as in the book. Without roll (p = phi = 0) it reduces to the bicycle model (Eq. 4.58).</p>
</html>"));
end RollModel;
