"""Where the paper contradicts itself or is silent (docs/paper_notes.md items 1-16), and
what seajax does."""

__all__ = ["DEVIATIONS"]

# (item of docs/paper_notes.md, topic, seajax's decision, where in seajax)
DEVIATIONS = [
    (1, "Damper sign (Eq. 16/17 vs Eq. 12)",
     "Eq. 12's passive `-(2C1 + C2)/(M2+M3)` is used; a test shows Eq. 17's sign injects "
     "energy once C2 > 2 C1.", "seajax.linear_model"),
    (2, "Load input dropped (Eq. 19)",
     "B is 4x2 (Eq. 18): F_load enters the output mass.", "seajax.linear_model"),
    (3, "F_load treated as a control",
     "The controller commands F_m only; F_load is a disturbance to reject (1x1 R).",
     "seajax.lqr, closed loop"),
    (4, "Lead-screw force Eq. 11 not a force",
     "F = 2 pi eta T / lead with a rigid kinematic tie x1 = lead theta / (2 pi); lead 8 mm, "
     "eta 0.4 (assumed: Tr8x8 screw).", "seajax.SEAParams, stepper model"),
    (5, "Stepper equations (Eqs. 1-10)",
     "Phase-b back-emf is the cosine (Eq. 2); phase torques add (Eq. 7), not averaged "
     "(Eqs. 8-10); rotor viscous friction and detent torque added; p = N_r = 50; two "
     "drives: open-loop microstepping and commutated torque mode, both current-regulated.",
     "seajax._plant.stepper"),
    (6, "Stiffness 0.01 N/m (Table 3) vs 50-100 N/mm (Table 2)",
     "Table 2's 50 N/mm per spring is the default; C1 = C2 = 0.01 N s/m kept as given.",
     "seajax.SEAParams"),
    (7, "Step rate 50 Hz vs 150-350 rpm",
     "Table 2's speeds are used (microstepping, 600 rpm speed limit); 50 full steps/s "
     "(15 rpm) is not a limit in seajax.", "seajax.motion_trials"),
    (8, "Rotor inertia 0.45 g m^2",
     "5.4e-6 kg m^2 (54 g cm^2, a NEMA 17 datasheet value) instead of 4.5e-4 kg m^2.",
     "seajax.SEAParams"),
    (9, "Forearm mass 2.1 kg vs 2.2 % of 70 kg; no moment arm",
     "2.1 kg kept as the paper's default; patients use 2.2 % of body mass "
     "(`forearm_mass_from_body`); an optional `arm_ratio` scales Eq. 21 for a linkage.",
     "seajax.forearm_load"),
    (10, "Identification signals unspecified; M2 and M3 move as one",
     "Inputs: commanded motor speed and PWM duty (microstepping drive); outputs: carriage "
     "and output-plate velocities; excitation, sample time, noise and length are stated in "
     "the configuration.", "seajax.ident"),
    (11, "ARMAX filed as nonlinear; orders not given",
     "ARMAX is treated as the linear model it is; orders come from the configuration and a "
     "small order search.", "seajax.ident"),
    (12, "\"15 hidden layers\"",
     "One hidden layer of 15 neurons (fitnet(15)); static 2-15-2 and NARX regressors both "
     "offered.", "seajax.ident"),
    (13, "NRMSE undefined",
     "NRMSE is reported with its normalisation named (mean, range, std).", "seajax.ident"),
    (14, "PSO dimensions: Q = qI, R = rI depends only on q/r",
     "The paper's 2-D search is reproduced and shown to be a ridge; an improved log-scaled "
     "diagonal parametrisation (n + m dimensions) is added.", "seajax.pso, tuning"),
    (15, "Table 7: PSO-LQR worse than LQR yet called better",
     "seajax reports its own numbers; a tuned controller is never worse than the default on "
     "the cost it was tuned for (tested).", "tuning, report"),
    (16, "Set-point tracking needs feed-forward or integral action",
     "Both are provided: integral action on the end-effector position (LQI, the benchmark) "
     "and reference feed-forward.", "seajax.lqr"),
]
