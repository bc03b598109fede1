within ;
package ReflearnStage
  "Closed-loop piezo stage of reflearn (fmus/PiezoStage) as blocks to wire: the sampled servo and the stage"
  import SI = Modelica.Units.SI;

  package Functions "The exact Bouc-Wen jump and a table interpolation"
    function boucWenJump
      "Exact Bouc-Wen (n = 1) update of h over a jump du of the applied voltage (axis_bouc_wen_jump() in fmus/common/piezo_axis.h)"
      // dh/du = Ad - beta*|du|/du*h - gamma*|h|: on each side of h = 0 this is linear in h,
      // so it is integrated exactly; a zero crossing of h splits the jump into two passes.
      input Real h "hysteresis voltage before the jump [V]";
      input Real du "jump of the applied voltage [V]";
      input Real Ad;
      input Real beta;
      input Real gamma;
      output Real hNew "hysteresis voltage after the jump [V]";
    protected
      Real s;
      Real sh;
      Real c;
      Real hinf;
      Real next;
      Real du0;
      Real rest;
      Integer pass;
      Boolean done;
    algorithm
      hNew := h;
      rest := du;
      done := du == 0;
      s := if du > 0 then 1.0 else -1.0;
      pass := 0;
      while pass < 2 and not done loop
        sh := if hNew > 0 then 1.0 elseif hNew < 0 then -1.0 else s;
        c := beta*s + gamma*sh;
        if abs(c) < 1e-12 then
          hNew := hNew + Ad*rest;
          done := true;
        else
          hinf := Ad/c;
          next := hinf + (hNew - hinf)*exp(-c*rest);
          if next*hNew >= 0 or hNew == 0 then
            hNew := next;
            done := true;
          else
            // h reaches zero after du0 of the jump: restart from h = 0 with the rest
            du0 := -log(hinf/(hinf - hNew))/c;
            hNew := 0;
            rest := rest - du0;
            done := rest == 0;
          end if;
        end if;
        pass := pass + 1;
      end while;
    end boucWenJump;

    function tableValue
      "Linear interpolation in a table (tt strictly increasing), held constant outside it"
      // A linear search: rumoca 0.10.2 rejected the binary-search versions tried
      // (array reads indexed by a variable assigned inside the loop).
      input Real t;
      input Real tt[:];
      input Real yy[size(tt, 1)];
      output Real y;
    protected
      Real tc;
      Integer i;
    algorithm
      tc := min(max(t, tt[1]), tt[size(tt, 1)]);
      i := 1;
      while i < size(tt, 1) - 1 and tc > tt[i + 1] loop
        i := i + 1;
      end while;
      y := yy[i] + (yy[i + 1] - yy[i])*(tc - tt[i])/(tt[i + 1] - tt[i]);
    end tableValue;
    annotation(Documentation(info = "<html><p>Functions the blocks use: <code>boucWenJump</code> is
  <code>axis_bouc_wen_jump()</code> of <code>fmus/common/piezo_axis.h</code>.</p></html>"));
  end Functions;

  block Servo
    "Sampled servo controller (PID with anti-windup, PD of Eq. 4, first-order LADRC or none), amplifier limits
     and computation delay; x_r and y read at the samples, u held between them"
    parameter SI.Time Ts = 1e-4 "controller sample time";
    parameter Integer controller = 0 "0 = PID, 1 = PD of Eq. (4), 2 = first-order LADRC, 3 = none (u = u_ff)";
    parameter Integer delay_samples = 1 "computation delay of the controller, in samples";
    parameter Real Kp(unit = "V/um") = 0.01 "PID proportional gain";
    parameter Real Ki(unit = "V/(um.s)") = 800 "PID integral gain";
    parameter Real Kd(unit = "V.s/um") = 0 "PID derivative gain";
    parameter Real pd_K(unit = "V.s/um") = 2e-6 "gain K of the PD law";
    parameter Real pd_alpha(unit = "1/s") = 5000 "alpha of the PD law";
    parameter Real ladrc_b0(unit = "um/(V.s)") = 200 "LADRC input gain b0";
    parameter SI.AngularFrequency ladrc_w0 = 250 "LADRC observer bandwidth";
    parameter SI.AngularFrequency ladrc_wc = 700 "LADRC controller bandwidth";
    parameter SI.Voltage u_min = -30 "amplifier lower voltage limit";
    parameter SI.Voltage u_max = 150 "amplifier upper voltage limit";
    Modelica.Blocks.Interfaces.RealInput x_r(unit = "um") "reference position";
    Modelica.Blocks.Interfaces.RealInput y(unit = "um") "measured position";
    Modelica.Blocks.Interfaces.RealInput u_ff(unit = "V") "feedforward voltage, added before the limits";
    Modelica.Blocks.Interfaces.RealOutput u(start = 0, fixed = true, unit = "V") "amplifier voltage, held between samples";
    discrete Real r_s(start = 0, fixed = true, unit = "um") "reference as sampled";
    discrete Real y_s(start = 0, fixed = true, unit = "um") "measurement as sampled";
    discrete Real e(start = 0, fixed = true, unit = "um") "control error";
    discrete Real integ(start = 0, fixed = true, unit = "V") "PID integrator";
    discrete Real z1(start = 0, fixed = true, unit = "um") "LADRC observer: position estimate";
    discrete Real z2(start = 0, fixed = true, unit = "um/s") "LADRC observer: total disturbance estimate";
    discrete Real u_cmd(start = 0, fixed = true, unit = "V") "saturated command of this sample";
    discrete Real queue[max(delay_samples, 1)](each start = 0, each fixed = true, each unit = "V")
      "computation delay line, newest first";
    discrete Boolean first(start = true, fixed = true) "true until the first sample";
  protected
    discrete Real r_prev "reference of the previous sample (this one at the first) [um]";
    discrete Real y_prev "measurement of the previous sample (this one at the first) [um]";
    discrete Real dterm "PID derivative term [V]";
    discrete Real integ_try "integrator if it is allowed to integrate [V]";
    discrete Real u_pid_try "PID output with integ_try [V]";
    discrete Boolean windup "clamping anti-windup: integration is stopped";
    discrete Real eo "LADRC observer error [um]";
    discrete Real u_raw "controller output plus u_ff, before the amplifier limits [V]";
  equation
    when sample(0, Ts) then
      r_s = x_r;
      y_s = y;
      first = false;
      r_prev = if pre(first) then r_s else pre(r_s);
      y_prev = if pre(first) then y_s else pre(y_s);
      e = r_s - y_s;
      dterm = Kd*(e - pre(e))/Ts;
      integ_try = pre(integ) + Ki*Ts*e;
      u_pid_try = Kp*e + integ_try + dterm + u_ff;
      windup = (u_pid_try > u_max and e > 0) or (u_pid_try < u_min and e < 0);
      integ = if controller == 0 and not windup then integ_try else pre(integ);
      eo = y_s - pre(z1);
      z1 = if controller == 2 then pre(z1) + Ts*(pre(z2) + ladrc_b0*pre(u_cmd) + 2*ladrc_w0*eo) else pre(z1);
      z2 = if controller == 2 then pre(z2) + Ts*ladrc_w0^2*eo else pre(z2);
      u_raw = if controller == 0 then Kp*e + integ + dterm + u_ff
              elseif controller == 1 then pd_K*((r_s - r_prev)/Ts - (y_s - y_prev)/Ts + pd_alpha*e) + u_ff
              elseif controller == 2 then (ladrc_wc*(r_s - z1) - z2)/ladrc_b0 + u_ff
              else u_ff;
      u_cmd = min(max(u_raw, u_min), u_max);
      queue = cat(1, {u_cmd}, pre(queue[1:max(delay_samples, 1) - 1]));
      u = if delay_samples == 0 then u_cmd else pre(queue[max(delay_samples, 1)]);
    end when;
    annotation(Documentation(info = "<html><p>The servo of <code>axis_command()</code> / <code>axis_controller()</code>
  in <code>fmus/common/piezo_axis.h</code>: at each sample t_k it reads <code>x_r</code> and <code>y</code>, computes
  the command, saturates it to [u_min, u_max] and applies it <code>delay_samples</code> samples later; <code>u</code>
  is held until the next sample. Parameter names and defaults are those of the FMU.</p></html>"));
  end Servo;

  partial block PartialStage
    "Piezo stage (Eq. 2: mass-spring-damper, Bouc-Wen hysteresis, creep, disturbance) and a noise-free sensor,
     with a force f_c on its mass that an extending block defines (Stage: none; CoupledStage: the other axes')"
    parameter SI.Time Ts = 1e-4 "the instants at which the amplifier voltage u may change (the servo's samples)";
    parameter Real m(unit = "V.s2/um") = 6.332573977646111e-09 "effective mass";
    parameter Real b(unit = "V.s/um") = 7.957747154594768e-06 "effective damping";
    parameter Real k(unit = "V/um") = 1 "effective stiffness";
    parameter Real bw_Ad(unit = "1") = 0.33 "Bouc-Wen A*d";
    parameter Real bw_beta(unit = "1/V") = 0.025 "Bouc-Wen beta";
    parameter Real bw_gamma(unit = "1/V") = 0.008 "Bouc-Wen gamma";
    parameter Real creep_ratio(unit = "1") = 0.02 "share of the static response that arrives by creep";
    parameter SI.Time creep_tau = 0.5 "creep time constant";
    parameter SI.Voltage dist_amp = 0 "amplitude of the periodic disturbance";
    parameter SI.Frequency dist_freq = 50 "frequency of the periodic disturbance";
    parameter SI.Angle dist_phase = 0 "phase of the periodic disturbance at t = 0";
    parameter Real sensor_gain(unit = "1") = 1 "measured / true position";
    parameter Real quant_step(unit = "um") = 0 "sensor quantisation step (0 = off)";
    Modelica.Blocks.Interfaces.RealInput u(unit = "V") "amplifier voltage (taken at the samples)";
    Modelica.Blocks.Interfaces.RealInput d(unit = "V") "disturbance v_d of Eq. (2)";
    Modelica.Blocks.Interfaces.RealOutput x(unit = "um") "measured position";
    Modelica.Blocks.Interfaces.RealOutput x_true(start = 0, fixed = true, unit = "um") "true position";
    Real v(start = 0, fixed = true, unit = "um/s") "velocity";
    Real c(start = 0, fixed = true, unit = "V") "creep state";
    Real v_d(unit = "V") "total disturbance voltage";
    Real f(unit = "V") "voltage driving the linear dynamics";
    discrete Real u_s(start = 0, fixed = true, unit = "V") "amplifier voltage as sampled";
    discrete Real h(start = 0, fixed = true, unit = "V") "Bouc-Wen hysteresis voltage";
    Real F(unit = "V") "force of the axis's own dynamics on its mass: -k x - b v + (1 - a) f + a c";
    Real f_c(unit = "V") "force on the mass from outside the axis (coupling)";
  equation
    x = if quant_step > 0 then quant_step*floor(sensor_gain*x_true/quant_step + 0.5) else sensor_gain*x_true;
    v_d = d + dist_amp*sin(2*Modelica.Constants.pi*dist_freq*time + dist_phase);
    f = u_s - h - v_d;
    der(x_true) = v;
    F = -k*x_true - b*v + (1 - creep_ratio)*f + creep_ratio*c;
    m*der(v) = F + f_c;
    creep_tau*der(c) = f - c;
    when sample(0, Ts) then
      u_s = u;
      h = Functions.boucWenJump(pre(h), u_s - pre(u_s), bw_Ad, bw_beta, bw_gamma);
    end when;
    annotation(Documentation(info = "<html><p>Between samples a continuous ODE,
  m x'' + b x' + k x = (1-a) f + a c, tau c' = f - c, f = u - h - v_d; the Bouc-Wen state h is rate
  independent and jumps with u at the samples (exactly, <code>Functions.boucWenJump</code>). The sensor
  is noise-free: x = sensor_gain x_true, optionally quantised. The force f_c on the mass is left to the
  extending block.</p></html>"));
  end PartialStage;

  block Stage
    "Piezo stage (Eq. 2: mass-spring-damper, Bouc-Wen hysteresis, creep, disturbance) and a noise-free sensor"
    extends PartialStage;
  equation
    f_c = 0;
    annotation(Documentation(info = "<html><p>One axis on its own (<code>fmus/PiezoStage</code>): PartialStage
  with no force from outside, m x'' + b x' + k x = (1-a) f + a c, tau c' = f - c, f = u - h - v_d; the Bouc-Wen
  state h is rate independent and jumps with u at the samples (exactly, <code>Functions.boucWenJump</code>). The
  sensor is noise-free: x = sensor_gain x_true, optionally quantised.</p></html>"));
  end Stage;

  block CoupledStage "A Stage axis whose mass also feels a force from the other axes (an axis of XYStage)"
    extends PartialStage;
    Modelica.Blocks.Interfaces.RealInput f_in(unit = "V") "force on the mass from the other axes (Coupling)";
    Modelica.Blocks.Interfaces.RealOutput F_own(unit = "V") "the axis's own force F, for the Coupling";
  equation
    f_c = f_in;
    F_own = F;
    annotation(Documentation(info = "<html><p>m x'' = F + f_in with the axis's own force F = -k x - b x' + (1-a) f
  + a c (PartialStage), which it gives out as <code>F_own</code>; <code>Coupling</code> computes f_in from both
  axes.</p></html>"));
  end CoupledStage;

  block Coupling
    "Stiffness and inertial coupling of two axes (fmus/XYStage): the force on each axis's mass from the other"
    parameter Real m_x(unit = "V.s2/um") = 6.332573977646111e-09 "effective mass of X";
    parameter Real m_y(unit = "V.s2/um") = 1.1257909293593087e-08 "effective mass of Y";
    parameter Real k_x(unit = "V/um") = 1 "effective stiffness of X";
    parameter Real k_y(unit = "V/um") = 1 "effective stiffness of Y";
    parameter Real k_xy(unit = "1") = 0.02 "stiffness coupling: at rest with no force of its own, x = k_xy y";
    parameter Real k_yx(unit = "1") = 0.03 "stiffness coupling: at rest with no force of its own, y = k_yx x";
    parameter Real m_xy(unit = "1") = 0.02 "inertial coupling: y'' adds m_xy y'' to x''";
    parameter Real m_yx(unit = "1") = 0.03 "inertial coupling: x'' adds m_yx x'' to y''";
    Modelica.Blocks.Interfaces.RealInput F_x(unit = "V") "X's own force";
    Modelica.Blocks.Interfaces.RealInput F_y(unit = "V") "Y's own force";
    Modelica.Blocks.Interfaces.RealInput x(unit = "um") "true position of X";
    Modelica.Blocks.Interfaces.RealInput y(unit = "um") "true position of Y";
    Modelica.Blocks.Interfaces.RealOutput f_x(unit = "V") "force on X's mass from Y";
    Modelica.Blocks.Interfaces.RealOutput f_y(unit = "V") "force on Y's mass from X";
    Real G_x(unit = "V") "X's force with the stiffness coupling";
    Real G_y(unit = "V") "Y's force with the stiffness coupling";
    Real a_x(unit = "um/s2") "acceleration of X";
    Real a_y(unit = "um/s2") "acceleration of Y";
  equation
    G_x = F_x + k_xy*k_x*y;
    G_y = F_y + k_yx*k_y*x;
    a_x = (G_x/m_x + m_xy*G_y/m_y)/(1 - m_xy*m_yx);
    a_y = (G_y/m_y + m_yx*G_x/m_x)/(1 - m_xy*m_yx);
    f_x = m_x*a_x - F_x;
    f_y = m_y*a_y - F_y;
    annotation(Documentation(info = "<html><p>M [x''; y''] + B [x'; y'] + K [x; y] = [own forcing of X; of Y] with
  M = [m_x, -m_xy m_x; -m_yx m_y, m_y], K = [k_x, -k_xy k_x; -k_yx k_y, k_y] (B diagonal): the accelerations
  solved from M a = G (G: each axis's own force F plus its stiffness coupling), and the force on each mass beyond
  its own, f = m a - F. No derivative is needed: F is a function of the states. See fmus/XYStage/README.md.</p></html>"));
  end Coupling;

  block XYStage
    "Closed-loop XY stage (fmus/XYStage): a Servo and a CoupledStage per axis, and their Coupling"
    parameter SI.Time Ts = 1e-4 "sample time of both servos";
    parameter Real k_xy(unit = "1") = 0.02 "stiffness coupling Y -> X (Coupling)";
    parameter Real k_yx(unit = "1") = 0.03 "stiffness coupling X -> Y";
    parameter Real m_xy(unit = "1") = 0.02 "inertial coupling Y -> X";
    parameter Real m_yx(unit = "1") = 0.03 "inertial coupling X -> Y";
    Modelica.Blocks.Interfaces.RealInput x_r(unit = "um") "reference of X";
    Modelica.Blocks.Interfaces.RealInput y_r(unit = "um") "reference of Y";
    Modelica.Blocks.Interfaces.RealInput u_ff_x(unit = "V") "feedforward voltage of X";
    Modelica.Blocks.Interfaces.RealInput u_ff_y(unit = "V") "feedforward voltage of Y";
    Modelica.Blocks.Interfaces.RealInput d_x(unit = "V") "disturbance of X";
    Modelica.Blocks.Interfaces.RealInput d_y(unit = "V") "disturbance of Y";
    Modelica.Blocks.Interfaces.RealOutput x(unit = "um") "measured position of X";
    Modelica.Blocks.Interfaces.RealOutput y(unit = "um") "measured position of Y";
    Servo servoX(Ts = Ts) "X's servo";
    Servo servoY(Ts = Ts) "Y's servo";
    CoupledStage stageX(Ts = Ts) "X";
    CoupledStage stageY(Ts = Ts, m = 1.1257909293593087e-08, b = 1.0610329539459688e-05) "Y: 1.5 kHz resonance";
    Coupling coupling(m_x = stageX.m, m_y = stageY.m, k_x = stageX.k, k_y = stageY.k, k_xy = k_xy, k_yx = k_yx,
      m_xy = m_xy, m_yx = m_yx) "the coupling of the two";
  equation
    connect(x_r, servoX.x_r);
    connect(u_ff_x, servoX.u_ff);
    connect(servoX.u, stageX.u);
    connect(d_x, stageX.d);
    connect(stageX.x, servoX.y);
    connect(stageX.x, x);
    connect(y_r, servoY.x_r);
    connect(u_ff_y, servoY.u_ff);
    connect(servoY.u, stageY.u);
    connect(d_y, stageY.d);
    connect(stageY.x, servoY.y);
    connect(stageY.x, y);
    connect(stageX.F_own, coupling.F_x);
    connect(stageY.F_own, coupling.F_y);
    connect(stageX.x_true, coupling.x);
    connect(stageY.x_true, coupling.y);
    connect(coupling.f_x, stageX.f_in);
    connect(coupling.f_y, stageY.f_in);
    annotation(Documentation(info = "<html><p>The FMU <code>XYStage</code> as blocks: each axis is a Servo and a
  CoupledStage (the defaults of PiezoStage; Y with its 1.5 kHz resonance), and Coupling puts the 2x2 stiffness and
  inertia coupling between the two masses. Other parameters of an axis: modify its components, e.g.
  <code>stageY(k = 1.2)</code>, <code>servoX(Kp = 0.02)</code>. The FMU's names map as x_r, y_r, u_ff_x, u_ff_y,
  d_x, d_y, x, y; its NAME_x / NAME_y are servoX.NAME or stageX.NAME / servoY.NAME or stageY.NAME.</p></html>"));
  end XYStage;

  package Sources "Signals for the examples"
    block StepAndSine "y = a step plus a sine"
      parameter SI.Time t_step = 1e-3 "time of the step";
      parameter Real step_height(unit = "um") = 10 "step height";
      parameter Real sine_amp(unit = "um") = 5 "amplitude of the sine";
      parameter SI.Frequency sine_freq = 20 "frequency of the sine";
      Modelica.Blocks.Interfaces.RealOutput y(unit = "um") "the signal";
    equation
      y = (if time >= t_step then step_height else 0) + sine_amp*sin(2*Modelica.Constants.pi*sine_freq*time);
      annotation(Documentation(info = "<html><p>A reference for the examples.</p></html>"));
    end StepAndSine;

    block Constant "y = k"
      parameter Real k = 0 "the value";
      Modelica.Blocks.Interfaces.RealOutput y "the signal";
    equation
      y = k;
      annotation(Documentation(info = "<html><p>A constant signal (as Modelica.Blocks.Sources.Constant).</p></html>"));
    end Constant;
    annotation(Documentation(info = "<html><p>Signal sources; in a diagram the MSL's
  Modelica.Blocks.Sources serve as well.</p></html>"));
  end Sources;

  package Examples "Wired closed loops"
    model StepAndSine "The servo and the stage in a loop, x_r = 10 um step at 1 ms + 5 um sin(2 pi 20 t)"
      Sources.StepAndSine reference "x_r";
      Sources.Constant feedforward(k = 0) "u_ff [V]";
      Sources.Constant disturbance(k = 0) "d [V]";
      Servo servo "the sampled controller";
      Stage stage "the stage and its sensor";
    equation
      connect(reference.y, servo.x_r);
      connect(feedforward.y, servo.u_ff);
      connect(servo.u, stage.u);
      connect(disturbance.y, stage.d);
      connect(stage.x, servo.y);
      annotation(experiment(StartTime = 0, StopTime = 0.1, Interval = 1e-4, Tolerance = 1e-10),
        Documentation(info = "<html><p>What <code>tests/test_modelica.py</code> runs against the FMU
  <code>PiezoStage</code> (noise_rms = 0) with the same input: x and u agree to 1e-6 um and V.</p></html>"));
    end StepAndSine;

    model XYStepAndSine
      "XYStage in closed loop: x_r = 10 um step at 1 ms + 5 um sin(2 pi 20 t), y_r = 20 um step at 2 ms + 8 um sin(2 pi 30 t)"
      Sources.StepAndSine referenceX "x_r";
      Sources.StepAndSine referenceY(t_step = 2e-3, step_height = 20, sine_amp = 8, sine_freq = 30) "y_r";
      Sources.Constant zero(k = 0) "u_ff_x, u_ff_y, d_x, d_y [V]";
      XYStage stage "the XY stage";
    equation
      connect(referenceX.y, stage.x_r);
      connect(referenceY.y, stage.y_r);
      connect(zero.y, stage.u_ff_x);
      connect(zero.y, stage.u_ff_y);
      connect(zero.y, stage.d_x);
      connect(zero.y, stage.d_y);
      annotation(experiment(StartTime = 0, StopTime = 0.1, Interval = 1e-4, Tolerance = 1e-10),
        Documentation(info = "<html><p>What <code>tests/test_xy_stage.py</code> runs against the FMU
  <code>XYStage</code> (noise_rms_x = noise_rms_y = 0) with the same inputs.</p></html>"));
    end XYStepAndSine;
    annotation(Documentation(info = "<html><p>Examples to simulate.</p></html>"));
  end Examples;

  annotation(uses(Modelica(version = "4.0.0")), version = "1.0.0",
    Documentation(info = "<html><p>The closed-loop piezo stage of reflearn as two blocks to wire in a diagram:
  <code>Servo</code> (sampled at Ts: x_r, y, u_ff in; u out) and <code>Stage</code> (u, d in; x, x_true out), and the
  XY stage <code>XYStage</code> (fmus/XYStage) built from them: two Servos, two CoupledStages and their Coupling; with
  Modelica.Blocks connectors and units on every signal and parameter (um, V, s; the names and defaults of the FMU
  <code>PiezoStage</code>). <code>Examples.StepAndSine</code> wires them. See modelica/README.md.</p></html>"));
end ReflearnStage;
