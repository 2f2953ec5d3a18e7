within LapSim.Engine;
package Examples "Worked examples of Section 3.3"
  annotation(Documentation(info="<html><p>Example 3.2: the linearised six-cylinder engine.</p></html>"));
end Examples;
