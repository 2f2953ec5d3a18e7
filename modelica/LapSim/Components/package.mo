within LapSim;
package Components "Physical components of the point-mass car"
  annotation(Documentation(info="<html><p>Physical components of the point-mass car. Each one is a single balance or constitutive law between power bonds: rotational (w, flow tau) and translational (v, flow f).</p></html>"));
end Components;
