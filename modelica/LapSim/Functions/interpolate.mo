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
end interpolate;
