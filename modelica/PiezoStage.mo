within ;
package PiezoStage
  "Closed-loop piezo stage: the plant and servo controller of fmus/PiezoStage/model.c in plain Modelica"
  // No Modelica Standard Library is used (rumoca ships none), so pi is declared here.
  constant Real pi = 3.141592653589793;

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

  partial model Stage
    "Plant (Eq. 2: mass-spring-damper, Bouc-Wen hysteresis, creep, disturbance) and sampled servo controller.
     Extend it and give equations for x_r, u_ff and d (the FMU's inputs)."
    // ---- controller and amplifier (names and defaults as in model.toml) ----
    parameter Real Ts = 1e-4 "controller sample time [s]";
    parameter Integer controller = 0 "0 = PID, 1 = PD of Eq. (4), 2 = first-order LADRC, 3 = none (u = u_ff)";
    parameter Integer delay_samples = 1 "computation delay of the controller, in samples";
    parameter Real Kp = 0.01 "PID proportional gain [V/um]";
    parameter Real Ki = 800 "PID integral gain [V/(um.s)]";
    parameter Real Kd = 0 "PID derivative gain [V.s/um]";
    parameter Real pd_K = 2e-6 "gain K of the PD law [V.s/um]";
    parameter Real pd_alpha = 5000 "alpha of the PD law [1/s]";
    parameter Real ladrc_b0 = 200 "LADRC input gain b0 [um/(V.s)]";
    parameter Real ladrc_w0 = 250 "LADRC observer bandwidth [rad/s]";
    parameter Real ladrc_wc = 700 "LADRC controller bandwidth [rad/s]";
    parameter Real u_min = -30 "amplifier lower voltage limit [V]";
    parameter Real u_max = 150 "amplifier upper voltage limit [V]";
    // ---- plant ----
    parameter Real m = 6.332573977646111e-09 "effective mass [V.s2/um]";
    parameter Real b = 7.957747154594768e-06 "effective damping [V.s/um]";
    parameter Real k = 1 "effective stiffness [V/um]";
    parameter Real bw_Ad = 0.33 "Bouc-Wen A*d";
    parameter Real bw_beta = 0.025 "Bouc-Wen beta [1/V]";
    parameter Real bw_gamma = 0.008 "Bouc-Wen gamma [1/V]";
    parameter Real creep_ratio = 0.02 "share of the static response that arrives by creep";
    parameter Real creep_tau = 0.5 "creep time constant [s]";
    parameter Real dist_amp = 0 "amplitude of the periodic disturbance [V]";
    parameter Real dist_freq = 50 "frequency of the periodic disturbance [Hz]";
    parameter Real dist_phase = 0 "phase of the periodic disturbance at t = 0 [rad]";
    // ---- sensor (noise-free) ----
    parameter Real sensor_gain = 1 "measured / true position";
    parameter Real quant_step = 0 "sensor quantisation step [um] (0 = off)";

    // ---- inputs, bound by the extending model ----
    Real x_r "reference position [um]";
    Real u_ff "feedforward voltage [V]";
    Real d "disturbance voltage [V]";
    // ---- outputs (FMU names) ----
    Real x "measured position [um] (noise-free sensor)";
    Real x_true(start = 0, fixed = true) "true stage position [um]";
    discrete Real u(start = 0, fixed = true) "amplifier voltage applied during the current sample [V]";
    // ---- continuous plant state ----
    Real v(start = 0, fixed = true) "stage velocity [um/s]";
    Real c(start = 0, fixed = true) "creep state [V]";
    Real v_d "total disturbance voltage [V]";
    Real f "voltage driving the linear dynamics [V]";
    // ---- discrete state, updated at the sample instants ----
    discrete Real h(start = 0, fixed = true) "Bouc-Wen hysteresis voltage [V]";
    discrete Real r_s(start = 0, fixed = true) "reference as sampled by the controller [um]";
    discrete Real y_s(start = 0, fixed = true) "measurement used by the controller [um]";
    discrete Real e(start = 0, fixed = true) "control error [um]";
    discrete Real integ(start = 0, fixed = true) "PID integrator [V]";
    discrete Real z1(start = 0, fixed = true) "LADRC observer: position estimate [um]";
    discrete Real z2(start = 0, fixed = true) "LADRC observer: total disturbance estimate [um/s]";
    discrete Real u_cmd(start = 0, fixed = true) "saturated controller command of this sample [V]";
    discrete Real queue[max(delay_samples, 1)](each start = 0, each fixed = true)
      "computation delay line, newest first";
    discrete Boolean first(start = true, fixed = true) "true until the first sample";
  protected
    discrete Real r_prev "reference of the previous sample (this one at the first)";
    discrete Real y_prev "measurement of the previous sample (this one at the first)";
    discrete Real dterm "PID derivative term [V]";
    discrete Real integ_try "integrator if it is allowed to integrate [V]";
    discrete Real u_pid_try "PID output with integ_try [V]";
    discrete Boolean windup "clamping anti-windup: integration is stopped";
    discrete Real eo "LADRC observer error [um]";
    discrete Real u_raw "controller output plus u_ff, before the amplifier limits [V]";
  equation
    // ---- sensor: gain and optional quantisation (floor(.+0.5) for C's round) ----
    x = if quant_step > 0 then quant_step*floor(sensor_gain*x_true/quant_step + 0.5)
        else sensor_gain*x_true;
    // ---- linear dynamics between samples: m x'' + b x' + k x = (1-a) f + a c, c' = (f - c)/tau ----
    v_d = d + dist_amp*sin(2*pi*dist_freq*time + dist_phase);
    f = u - h - v_d;
    der(x_true) = v;
    m*der(v) = -k*x_true - b*v + (1 - creep_ratio)*f + creep_ratio*c;
    creep_tau*der(c) = f - c;
    // ---- the controller, as model_sample()/controller() in model.c ----
    when sample(0, Ts) then
      r_s = x_r;
      y_s = x;
      first = false;
      r_prev = if pre(first) then r_s else pre(r_s);
      y_prev = if pre(first) then y_s else pre(y_s);
      e = r_s - y_s;
      // PID with clamping anti-windup (no integration further into saturation)
      dterm = Kd*(e - pre(e))/Ts;
      integ_try = pre(integ) + Ki*Ts*e;
      u_pid_try = Kp*e + integ_try + dterm + u_ff;
      windup = (u_pid_try > u_max and e > 0) or (u_pid_try < u_min and e < 0);
      integ = if controller == 0 and not windup then integ_try else pre(integ);
      // first-order LADRC: extended state observer, then the control law
      eo = y_s - pre(z1);
      z1 = if controller == 2 then pre(z1) + Ts*(pre(z2) + ladrc_b0*pre(u_cmd) + 2*ladrc_w0*eo) else pre(z1);
      z2 = if controller == 2 then pre(z2) + Ts*ladrc_w0^2*eo else pre(z2);
      u_raw = if controller == 0 then Kp*e + integ + dterm + u_ff
              elseif controller == 1 then pd_K*((r_s - r_prev)/Ts - (y_s - y_prev)/Ts + pd_alpha*e) + u_ff
              elseif controller == 2 then (ladrc_wc*(r_s - z1) - z2)/ladrc_b0 + u_ff
              else u_ff;
      u_cmd = min(max(u_raw, u_min), u_max);
      // computation delay: the command of sample k is applied from sample k + delay_samples
      queue = cat(1, {u_cmd}, pre(queue[1:max(delay_samples, 1) - 1]));
      u = if delay_samples == 0 then u_cmd else pre(queue[max(delay_samples, 1)]);
      // Bouc-Wen is rate independent and u is piecewise constant: h jumps with u only
      h = boucWenJump(pre(h), u - pre(u), bw_Ad, bw_beta, bw_gamma);
    end when;
  end Stage;

  package Examples
    model StepAndSine
      "Reference: 10 um step at t = 1 ms plus 5 um*sin(2*pi*20*t); simulate over 0.1 s"
      extends Stage;
      parameter Real t_step = 1e-3 "time of the step [s]";
      parameter Real step_height = 10 "step height [um]";
      parameter Real sine_amp = 5 "amplitude of the sine [um]";
      parameter Real sine_freq = 20 "frequency of the sine [Hz]";
      parameter Real u_ff_const = 0 "constant feedforward voltage [V]";
      parameter Real d_const = 0 "constant disturbance voltage [V]";
    equation
      x_r = (if time >= t_step then step_height else 0) + sine_amp*sin(2*pi*sine_freq*time);
      u_ff = u_ff_const;
      d = d_const;
    end StepAndSine;

    model Step
      "Reference: 10 um step at t = 1 ms; simulate over 0.1 s"
      extends StepAndSine(sine_amp = 0);
    end Step;

    model TableReference
      "Reference from a time table (linear interpolation, held outside the table).
       A caller sets the table by extending this model, e.g.
       model T extends PiezoStage.Examples.TableReference(n = 3, tt = {0, 1e-3, 1}, yy = {0, 10, 10}); end T;"
      extends Stage;
      parameter Integer n = 3 "number of table points";
      parameter Real tt[n] = {0, 1e-3, 1} "table times [s], strictly increasing";
      parameter Real yy[n] = {0, 10, 10} "reference at the table times [um]";
      parameter Real u_ff_const = 0 "constant feedforward voltage [V]";
      parameter Real d_const = 0 "constant disturbance voltage [V]";
    equation
      x_r = tableValue(time, tt, yy);
      u_ff = u_ff_const;
      d = d_const;
    end TableReference;
  end Examples;
end PiezoStage;
