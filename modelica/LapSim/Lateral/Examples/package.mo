within LapSim.Lateral;
package Examples "Worked examples of Section 4.3"
  annotation(Documentation(info="<html><p>Example 4.5 (steady turning, understeer gradient) and
Example 4.6 (two- and three-DOF responses to a sine steer).</p></html>"));
end Examples;
