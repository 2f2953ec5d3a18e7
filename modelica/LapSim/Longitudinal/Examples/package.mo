within LapSim.Longitudinal;
package Examples "Worked examples of Section 4.2"
  annotation(Documentation(info="<html><p>Example 4.3 (braking) and its Problem 2; Problem 1 (a FWD start-up, traction-limited on a slippery road). Example 4.1's
coast-down runs on <code>LapSim.Vehicles.PointMassCar</code> (see <code>lapsim textbook</code>).</p></html>"));
end Examples;
