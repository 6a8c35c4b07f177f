# biped search: best of 98 evaluations, score 4.563 (horizon 30.0 s, cases [1, 2, 3, 4, 5])
paper:
  gravity: 9.81
  sampling_time_ns: 200000
  links:
    head:
      length: 0.24
      mass: 4.5
      damping: 0.5
    upper_body:
      length: 0.41
      mass: 21.5
      damping: 10.0
    middle_body:
      length: 0.1
      mass: 2.0
      damping: 10.0
    lower_body:
      length: 0.1
      mass: 2.0
      damping: 10.0
    upper_arm:
      length: 0.31
      mass: 2.3
      damping: 0.03
    lower_arm:
      length: 0.24
      mass: 1.4
      damping: 1.0
    hand:
      length: 0.18
      mass: 0.4
      damping: 2.0
    waist:
      length: 0.27
      mass: 2.0
      damping: 10.0
    upper_leg:
      length: 0.38
      mass: 7.3
      damping: 10.0
    lower_leg:
      length: 0.4
      mass: 3.4
      damping: 10.0
    foot:
      length: 0.07
      mass: 1.3
      damping: 10.0
  friction:
    mu_static: 1.0
    mu_kinetic: 0.7
  visual_lifting:
    psi_desired:
    - 0.0
    - 0.0
    - 2.3
    kp_x: 20.0
    kp_y: 290.0
  feedforward:
    A_t2: 10.0
    A_t3: 10.0
    A_t51: 20.0
    A_t52: 15.0
    A_t6: 20.0
    A_t71: 60.0
    A_t72: 40.0
    A_t73: 0.0
    A_w8: 50.0
    w_t2: 6.283185307179586
    w_t3: 6.283185307179586
    w_t51: 4.333231246330749
    w_t52: 3.396316436259508
    w_t6: 3.141592653589793
    w_w8: 3.396316436259508
    t5_switch_time_s: 1.0
    q7_float_limit: 0.6
    q7_contact_limit: 0.35
  cases:
    1:
      kpz: 1000.0
      d: 1.2
    2:
      kpz: 1050.0
      d: 1.0
    3:
      kpz: 1050.0
      d: 1.2
    4:
      kpz: 1100.0
      d: 0.8
    5:
      kpz: 1100.0
      d: 1.0
assumptions:
  ankle_height: 0.07
  hip_width: 0.27
  shoulder_offset: 0.17
  limb_radius: 0.05
  upper_body_box:
  - 0.3
  - 0.2
  - 0.41
  head_radius: 0.1
  slip_damping_kf1: 0.0
open_choices:
  q8_axis:
    value: roll
    choices:
    - twist
    - roll
  foot_length:
    value: 0.25171003469987013
    range:
    - 0.22
    - 0.28
  ankle_offset:
    value: 0.058175205356506485
    range:
    - 0.04
    - 0.08
  psi_point:
    value: head_centre
    choices:
    - head_top
    - head_centre
  psi_reference:
    value: ankle
    choices:
    - toe
    - ankle
    - heel
    - contact_point
  psi_reference_offset:
    value: 0.20566557814941447
    range:
    - -0.1
    - 0.5
  psi_axes:
    value: world_parallel
    choices:
    - world_parallel
    - head_fixed
  psi_reference_slide_time:
    value: 0.39524413841579176
    range:
    - 0.0
    - 0.6
  sign_t2:
    value: 1
    choices:
    - -1
    - 1
  sign_t3:
    value: -1
    choices:
    - -1
    - 1
  sign_t5:
    value: 1
    choices:
    - -1
    - 1
  sign_t6:
    value: -1
    choices:
    - -1
    - 1
  sign_t7:
    value: 1
    choices:
    - -1
    - 1
  sign_w8:
    value: -1
    choices:
    - -1
    - 1
  knee_stop:
    value: 0.06732644924372586
    range:
    - -0.1
    - 0.1
  knee_flexion_stop:
    value: null
    range:
    - -2.6
    - -0.8
  tiptoe_stop:
    value: 1.3816828522130775
    range:
    - 0.2
    - 2.5
  hip_range:
    value: null
    range:
    - -0.6
    - 2.2
  ankle_range:
    value:
    - -0.842505063864254
    - 0.4369675094382841
    range:
    - -1.0
    - 1.0
  waist_range:
    value: null
    range:
    - -1.5
    - 1.5
  stop_model:
    value: spring
    choices:
    - constraint
    - spring
  stop_stiffness:
    value: 647.3529392345439
    range:
    - 200.0
    - 20000.0
  stop_damping:
    value: 0.06477196634592272
    range:
    - 0.0
    - 200.0
  exchange_requires_airborne:
    value: true
    choices:
    - false
    - true
  min_step_time:
    value: 0.1264720726989751
    range:
    - 0.0
    - 0.5
  initial_free_hip:
    value: 0.34038645022737835
    range:
    - 0.0
    - 0.4
  initial_free_knee:
    value: -0.39159078545912385
    range:
    - -0.8
    - 0.0
  initial_free_ankle:
    value: 0.3831660109155698
    range:
    - -0.4
    - 0.4
  initial_lean:
    value: -0.043150274461588846
    range:
    - -0.1
    - 0.2
initial_state:
  support_side: left
simulation:
  fall_head_height: 1.0
  constraint_stabilization_rate: 50.0
  airborne_clearance: 0.005
  integrator: heun
  support_model: rooted
