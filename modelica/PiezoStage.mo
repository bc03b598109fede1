within ;
package PiezoStage
  "Closed-loop piezo stage with every parameter at the top level: ReflearnStage's Servo and Stage in a loop"
  // For hosts that bind inputs by equations and set parameters by name (rumoca's with_params):
  // the library to wire in a diagram is ReflearnStage (modelica/ReflearnStage/package.mo).
  constant Real pi = Modelica.Constants.pi;

  partial model Stage
    "ReflearnStage.Servo and ReflearnStage.Stage in a loop, their parameters here (names and defaults as in
     model.toml). Extend it and give equations for x_r, u_ff and d (the FMU's inputs)."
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
    parameter Real sensor_gain = 1 "measured / true position";
    parameter Real quant_step = 0 "sensor quantisation step [um] (0 = off)";
    ReflearnStage.Servo servo(Ts = Ts, controller = controller, delay_samples = delay_samples, Kp = Kp, Ki = Ki,
      Kd = Kd, pd_K = pd_K, pd_alpha = pd_alpha, ladrc_b0 = ladrc_b0, ladrc_w0 = ladrc_w0, ladrc_wc = ladrc_wc,
      u_min = u_min, u_max = u_max) "the sampled controller";
    ReflearnStage.Stage stage(Ts = Ts, m = m, b = b, k = k, bw_Ad = bw_Ad, bw_beta = bw_beta, bw_gamma = bw_gamma,
      creep_ratio = creep_ratio, creep_tau = creep_tau, dist_amp = dist_amp, dist_freq = dist_freq,
      dist_phase = dist_phase, sensor_gain = sensor_gain, quant_step = quant_step) "the stage and its sensor";
    Real x_r "reference position [um]";
    Real u_ff "feedforward voltage [V]";
    Real d "disturbance voltage [V]";
    Real x "measured position [um] (noise-free sensor)";
    Real x_true "true stage position [um]";
    Real u "amplifier voltage applied during the current sample [V]";
    Real r_s "reference as sampled by the controller [um]";
    Real h "Bouc-Wen hysteresis voltage [V]";
  equation
    servo.x_r = x_r;
    servo.u_ff = u_ff;
    stage.d = d;
    connect(servo.u, stage.u);
    connect(stage.x, servo.y);
    x = stage.x;
    x_true = stage.x_true;
    u = servo.u;
    r_s = servo.r_s;
    h = stage.h;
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
      x_r = ReflearnStage.Functions.tableValue(time, tt, yy);
      u_ff = u_ff_const;
      d = d_const;
    end TableReference;
  end Examples;
end PiezoStage;
