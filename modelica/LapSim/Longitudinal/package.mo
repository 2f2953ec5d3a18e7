within LapSim;
package Longitudinal "Longitudinal vehicle motion of the textbook, Section 4.2: Eqs. 4.3-4.21"
  annotation(Documentation(info="<html>
<p>The textbook's longitudinal model, m du/dt = F<sub>x</sub> - W sin&Theta; - f W cos&Theta;
- 0.5 &rho; C<sub>d</sub> A (u + u<sub>w</sub>)<sup>2</sup> (Eq. 4.12), assembled from the point-mass
components of <code>LapSim.Components</code>, with the axle loads of Eqs. 4.7-4.8 and the
friction limit of Eq. 4.21.</p>
<p>Reference: the seed textbook chapters, Section 4.2 and Examples 4.1-4.3.</p>
</html>"));
end Longitudinal;
