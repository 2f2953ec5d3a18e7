within LapSim.Sources;
model HarmonicOscillator "Sine and cosine of amplitude A and frequency f from der(s) = 2 pi f c, der(c) = -2 pi f s"
  parameter Real amplitude(unit = "1") = 1 "Amplitude A of both outputs, in the unit of the signal driven";
  parameter Real frequency(unit = "Hz", min = 0) = 1 "Frequency f (0 gives the constants sine = 0, cosine = A)";
  Real s(start = 0, fixed = true, unit = "1") "Unit sine state, sin(2 pi f t)";
  Real c(start = 1, fixed = true, unit = "1") "Unit cosine state, cos(2 pi f t)";
  Real sine(unit = "1") "A sin(2 pi f t)";
  Real cosine(unit = "1") "A cos(2 pi f t)";
equation
  der(s) = 2 * 3.141592653589793 * frequency * c;
  der(c) = -2 * 3.141592653589793 * frequency * s;
  sine = amplitude * s;
  cosine = amplitude * c;
  annotation(Documentation(info="<html>
<p>d s/dt = 2&pi; f c, d c/dt = -2&pi; f s with s(0) = 0, c(0) = 1, so s = sin(2&pi; f t) and
c = cos(2&pi; f t) exactly; the integrator's error is the only difference.</p>
<p>sine = A s, cosine = A c. Used for the sine steering of Ex. 4.6 and the harmonic road of Ex. 4.8.</p>
</html>"));
end HarmonicOscillator;
