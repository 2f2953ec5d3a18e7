within LapSim;
package Engine "Control-oriented engine models of the textbook, Section 3.3: the linearised engine, Eqs. 3.1-3.12"
  annotation(Documentation(info="<html>
<p>The linearised engine of Cook and Powell (1988) as the textbook presents it (Fig. 3.6):
throttle airflow, manifold filling, pumping feedback, combustion torque and crankshaft
rotation, about an operating point (Table 3.1: a six-cylinder engine at 600 rpm).
Every variable is an increment about that point, in SI units; Table 3.1's English units are
converted in the examples.</p>
<p>Reference: the seed textbook chapters, Section 3.3 and Example 3.2.</p>
</html>"));
end Engine;
