within LapSim;
package Lateral "Linear lateral (handling) models of the textbook, Section 4.3: Eqs. 4.22-4.58"
  annotation(Documentation(info="<html>
<p>The two-DOF bicycle model (Eq. 4.50) and the three-DOF model with the roll of the sprung mass
(Eq. 4.56), both linearised about a constant forward speed u<sub>0</sub> with linear axle
cornering stiffnesses F<sub>y</sub> = C<sub>&alpha;</sub> &alpha; (Eq. 4.25). The cornering stiffnesses are those of an
axle, twice a tyre's.</p>
<p>Reference: the seed textbook chapters, Section 4.3 and Examples 4.5-4.6.</p>
</html>"));
end Lateral;
