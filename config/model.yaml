# vla_biped model: the humanoid of Shen, Li, Daiji, Minami (paper) plus the
# assumptions of the model card (shared/docs/model.md).  One file, loaded and
# validated by biped_sim.config.load_model(); unknown keys are errors.
#
# Sections:
#   paper        numbers the paper fixes (Table I, gains, amplitudes, mu, dt).
#                They may not be changed to make the robot walk.
#   assumptions  what the paper leaves open and the model card fixes
#                (geometry, inertia, centres of mass).
#   open_choices the model card's "Open choices": each has a value and the
#                documented allowed range (or list of candidates).
#   initial_state  the start posture (an open choice as well).
# Frames: world W has x lateral (to the robot's right), y forward, z up.
# Units: SI; time in the simulator is integer nanoseconds.

paper:
  gravity: 9.81                     # m/s^2
  sampling_time_ns: 200000          # 2.0e-4 s
  links:                            # Table I: length [m], mass [kg], joint viscous friction d_i [N m s/rad]
    head:         {length: 0.24, mass: 4.5,  damping: 0.5}
    upper_body:   {length: 0.41, mass: 21.5, damping: 10.0}
    middle_body:  {length: 0.10, mass: 2.0,  damping: 10.0}
    lower_body:   {length: 0.10, mass: 2.0,  damping: 10.0}
    upper_arm:    {length: 0.31, mass: 2.3,  damping: 0.03}
    lower_arm:    {length: 0.24, mass: 1.4,  damping: 1.0}
    hand:         {length: 0.18, mass: 0.4,  damping: 2.0}
    waist:        {length: 0.27, mass: 2.0,  damping: 10.0}
    upper_leg:    {length: 0.38, mass: 7.3,  damping: 10.0}
    lower_leg:    {length: 0.40, mass: 3.4,  damping: 10.0}
    foot:         {length: 0.07, mass: 1.3,  damping: 10.0}
  friction:
    mu_static: 1.0
    mu_kinetic: 0.7
  visual_lifting:                   # Eq. 17
    psi_desired: [0.0, 0.0, 2.30]   # m
    kp_x: 20.0                      # N/m
    kp_y: 290.0                     # N/m
  feedforward:                      # Eqs. 18-23 (amplitudes N m, frequencies rad/s)
    A_t2: 10.0
    A_t3: 10.0
    A_t51: 20.0
    A_t52: 15.0
    A_t6: 20.0
    A_t71: 60.0
    A_t72: 40.0
    A_t73: 0.0
    A_w8: 50.0
    w_t2: 6.283185307179586          # 2 pi
    w_t3: 6.283185307179586          # 2 pi
    w_t51: 4.333231246330749         # 2 pi / 1.45
    w_t52: 3.3963164362595084        # 2 pi / 1.85
    w_t6: 3.141592653589793          # pi
    w_w8: 3.3963164362595084         # 2 pi / 1.85
    t5_switch_time_s: 1.0            # Eq. 20: absolute simulated time
    q7_float_limit: 0.6              # Eq. 22 [rad]
    q7_contact_limit: 0.35           # Eq. 22 [rad]
  cases:                            # section V: Kp_z [N/m], D [-]
    1: {kpz: 1000.0, d: 1.2}
    2: {kpz: 1050.0, d: 1.0}
    3: {kpz: 1050.0, d: 1.2}
    4: {kpz: 1100.0, d: 0.8}
    5: {kpz: 1100.0, d: 1.0}

assumptions:
  ankle_height: 0.07                # = Table I foot length; ankle above the sole [m]
  hip_width: 0.27                   # = Table I waist length, hip to hip [m]
  shoulder_offset: 0.17             # shoulders at +-0.17 m from the trunk axis [m]
  limb_radius: 0.05                 # slender-cylinder radius of limbs and short trunk links [m]
  upper_body_box: [0.30, 0.20, 0.41]  # x (width), y (depth), z (height) [m]
  head_radius: 0.10                 # head as a uniform sphere [m]
  slip_damping_kf1: 0.0             # k_f1 of Eq. 14 [N s/m]; not given by the paper

open_choices:
  # Values: with these all five paper cases walk 30 s (43-47 exchanges) with the Heun integrator
  # and every walk settles onto its cycle (the section criterion of biped analyze): the model
  # card's "cases 4 and 5" set, scans, combinations and CMA-ES searches (biped search; the last,
  # searchS5, scored on walking and on settling, evaluation 27, its values as found: rounded to 4
  # decimals, case 2 falls at 8.4 s -- the walking islands are that narrow); docs/search.md.
  q8_axis:
    value: roll
    choices: [twist, roll]          # twist: about the trunk axis z; roll: lateral, about y
  foot_length:
    value: 0.25484843356380193
    range: [0.22, 0.28]             # heel to toe [m]
  ankle_offset:
    value: 0.05819554156382337
    range: [0.04, 0.08]             # ankle ahead of the heel [m]
  psi_point:
    value: head_centre
    choices: [head_top, head_centre]
  psi_reference:
    value: ankle
    choices: [toe, ankle, heel, contact_point]
  psi_reference_offset:
    value: 0.24475619747016678
    range: [-0.1, 0.5]              # forward offset of psi's reference [m]
  psi_axes:
    value: world_parallel
    choices: [world_parallel, head_fixed]
  psi_reference_slide_time:
    value: 0.43768393580644477
    range: [0.0, 0.6]               # T_ref: slide of psi's reference at an exchange [s]
  sign_t2: {value: 1, choices: [-1, 1]}
  sign_t3: {value: -1, choices: [-1, 1]}
  sign_t5: {value: 1, choices: [-1, 1]}
  sign_t6: {value: -1, choices: [-1, 1]}
  sign_t7: {value: 1, choices: [-1, 1]}
  sign_w8: {value: -1, choices: [-1, 1]}
  knee_stop:                        # knee hyperextension stop [rad]; null = off
    value: 0.05619870384718864
    range: [-0.1, 0.1]
  knee_flexion_stop:                # knee flexion limit [rad] (flexion is negative: knee >= limit); null = off
    value: null
    range: [-2.6, -0.8]             # human knee flexion reaches about 2.3-2.5 rad
  tiptoe_stop:                      # support foot's rotation about its toe or heel from flat [rad]; null = off
    value: 1.359294998486611
    range: [0.2, 2.5]               # a human toe-off ends near 1.0-1.2 rad (toe joint extension)
  hip_range:                        # hip range [extension, flexion] rad (thigh forward is +); null = off
    value: null
    range: [-0.6, 2.2]              # human: about -0.5 (extension) to 2.1 rad (flexion)
  ankle_range:                      # anatomical ankle range [low, high] rad; null = off
    value: [-0.8437708749526079, 0.6381618986094155]
    range: [-1.0, 1.0]
  waist_range:                      # q8 range [low, high] rad; null = off
    value: null
    range: [-1.5, 1.5]
  stop_model:                       # joint stops as unilateral constraints (plastic impact) or compliant spring-dampers
    value: spring
    choices: [constraint, spring]
  stop_stiffness:
    value: 296.18682704004243
    range: [200.0, 20000.0]         # N m/rad (spring stops)
  stop_damping:
    value: 0.781044920112894
    range: [0.0, 200.0]             # N m s/rad (spring stops)
  exchange_requires_airborne:
    value: true
    choices: [false, true]
  min_step_time:
    value: 0.12498632641044656
    range: [0.0, 0.5]               # s
  # Initial posture (model card: "upright with the free foot lifted; a step
  # stance; a small forward lean").  Anatomical angles, see docs/model.md.
  initial_free_hip:
    value: 0.36661999162103576
    range: [0.0, 0.4]               # free thigh forward of the pelvis [rad]
  initial_free_knee:
    value: -0.43087262498561046
    range: [-0.8, 0.0]              # free knee flexion is negative [rad]
  initial_free_ankle:
    value: 0.39498027290447735
    range: [-0.4, 0.4]              # free foot relative to its shank [rad]
  initial_lean:
    value: -0.03499347667620489
    range: [-0.1, 0.2]              # support ankle lean, positive forward [rad]

initial_state:
  support_side: left                # the supporting foot at t = 0 (left or right)

simulation:
  fall_head_height: 1.0             # the run ends as a fall when the head top is below this [m]
  constraint_stabilization_rate: 50.0  # Baumgarte rate of the contact/stop rows [1/s]; corrects round-off drift only
  airborne_clearance: 0.005         # the free foot counts as airborne (exchange rule) once both sole points are this high [m]
  integrator: heun                  # rk4 | heun | semi_implicit_euler: the one-step scheme at the sampling
                                    # time (docs/model.md, "Integrator"); its energy books are its own discrete work
  substep_tolerance: 0.5            # step-size control [rad/s, m/s]: an interval whose error estimate (end velocity
                                    # against the Euler step's) exceeds this is halved; the sampling time stays 2e-4 s
                                    # (docs/model.md, "Step-size control"); absent: off, the fixed step
  support_model: rooted             # rooted: the paper's Eq. 15, the support foot never leaves the floor (a pull
                                    # is held and reported); unilateral: a pulling support with no other contact
                                    # ends the run as `flight` (our rule, an option)
