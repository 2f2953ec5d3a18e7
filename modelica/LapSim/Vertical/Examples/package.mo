within LapSim.Vertical;
package Examples "Worked examples of Section 4.4"
  annotation(Documentation(info="<html><p>The quarter car with the book's normalised parameters
(Examples 4.8 and 4.9).</p></html>"));
end Examples;
