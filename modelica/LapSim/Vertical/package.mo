within LapSim;
package Vertical "Vertical (ride) motion of the textbook, Section 4.4: the two-DOF quarter car, Eqs. 4.61-4.64"
  annotation(Documentation(info="<html>
<p>The quarter car: sprung mass m_s on the suspension (k_s, c_s, an active force f in parallel),
unsprung mass m_us on the tyre (k_us, c_us), driven by the road's vertical velocity dz_0/dt.</p>
<p>Reference: the seed textbook chapters, Section 4.4 and Examples 4.8-4.9.</p>
</html>"));
end Vertical;
