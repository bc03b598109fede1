within ;
package ReflearnStage
  "Closed-loop piezo stage of reflearn (fmus/PiezoStage) as blocks to wire: the sampled servo and the stage"
  import SI = Modelica.Units.SI;

  package Functions "The exact Bouc-Wen jump and a table interpolation"
    function boucWenJump
      "Exact Bouc-Wen (n = 1) update of h over a jump du of the applied voltage (bouc_wen_jump() in model.c)"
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
  <code>bouc_wen_jump()</code> of <code>fmus/PiezoStage/model.c</code>.</p></html>"));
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
    annotation(Documentation(info = "<html><p>The servo of <code>model_sample()</code> / <code>controller()</code>
  in <code>fmus/PiezoStage/model.c</code>: at each sample t_k it reads <code>x_r</code> and <code>y</code>, computes
  the command, saturates it to [u_min, u_max] and applies it <code>delay_samples</code> samples later; <code>u</code>
  is held until the next sample. Parameter names and defaults are those of the FMU.</p></html>"));
  end Servo;

  block Stage
    "Piezo stage (Eq. 2: mass-spring-damper, Bouc-Wen hysteresis, creep, disturbance) and a noise-free sensor"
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
  equation
    x = if quant_step > 0 then quant_step*floor(sensor_gain*x_true/quant_step + 0.5) else sensor_gain*x_true;
    v_d = d + dist_amp*sin(2*Modelica.Constants.pi*dist_freq*time + dist_phase);
    f = u_s - h - v_d;
    der(x_true) = v;
    m*der(v) = -k*x_true - b*v + (1 - creep_ratio)*f + creep_ratio*c;
    creep_tau*der(c) = f - c;
    when sample(0, Ts) then
      u_s = u;
      h = Functions.boucWenJump(pre(h), u_s - pre(u_s), bw_Ad, bw_beta, bw_gamma);
    end when;
    annotation(Documentation(info = "<html><p>Between samples a continuous ODE,
  m x'' + b x' + k x = (1-a) f + a c, tau c' = f - c, f = u - h - v_d; the Bouc-Wen state h is rate
  independent and jumps with u at the samples (exactly, <code>Functions.boucWenJump</code>). The sensor
  is noise-free: x = sensor_gain x_true, optionally quantised.</p></html>"));
  end Stage;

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
    annotation(Documentation(info = "<html><p>Examples to simulate.</p></html>"));
  end Examples;

  annotation(uses(Modelica(version = "4.0.0")), version = "1.0.0",
    Documentation(info = "<html><p>The closed-loop piezo stage of reflearn as two blocks to wire in a diagram:
  <code>Servo</code> (sampled at Ts: x_r, y, u_ff in; u out) and <code>Stage</code> (u, d in; x, x_true out), with
  Modelica.Blocks connectors and units on every signal and parameter (um, V, s; the names and defaults of the FMU
  <code>PiezoStage</code>). <code>Examples.StepAndSine</code> wires them. See modelica/README.md.</p></html>"));
end ReflearnStage;
