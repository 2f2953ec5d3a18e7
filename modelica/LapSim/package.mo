within ;
package LapSim "Point-mass lap time vehicle models in the power-flow (effort x flow) style"
  annotation(Documentation(info="<html>
<p>Acausal components connected by power bonds: rotational (w, flow tau) and
translational (v, flow f). Velocity-based connectors keep the assembled DAE index 1.</p>
<p>Reference: point-mass model of 'Lap time simulations supported by experimental data',
Eqs. 2, 3 and 9-11.</p></html>"));
end LapSim;
