within LapSim.Functions;
function interpolate "Linear interpolation in a table with strictly increasing abscissa, clamped at both ends"
  input Real x "Abscissa";
  input Real xs[16] "Table abscissa, strictly increasing";
  input Real ys[16] "Table ordinate";
  output Real y "Interpolated ordinate";
algorithm
  y := ys[1];
  for i in 2:16 loop
    y := if x > xs[i - 1] then ys[i - 1] + (ys[i] - ys[i - 1]) * (min(x, xs[i]) - xs[i - 1]) / (xs[i] - xs[i - 1]) else y;
  end for;
  annotation(Documentation(info="<html><p>Linear interpolation in a 16-point table, clamped at both ends: <pre>y = y[i-1] + (y[i] - y[i-1]) (x - x[i-1]) / (x[i] - x[i-1])   for x[i-1] &lt; x &lt;= x[i]
y = y[1] for x &lt;= x[1], y = y[16] for x &gt;= x[16]</pre> The table length is fixed at 16: pymoca 0.12 cannot flatten a function whose arrays are sized by an input.</p></html>"));
end interpolate;
