# The defaults of an earlier commit with psi_reference_slide_time 0.375 and min_step_time 0.4: in case 1 a deferred exchange (min_step_time) came due one period after the free heel had lifted off (t = 0.4 s); see test_exchange_rules.py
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
    value: 0.2526
    range:
    - 0.22
    - 0.28
  ankle_offset:
    value: 0.0563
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
    value: 0.1949
    range:
    - -0.1
    - 0.5
  psi_axes:
    value: world_parallel
    choices:
    - world_parallel
    - head_fixed
  psi_reference_slide_time:
    value: 0.375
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
    value: 0.0637
    range:
    - -0.1
    - 0.1
  knee_flexion_stop:
    value: null
    range:
    - -2.6
    - -0.8
  tiptoe_stop:
    value: null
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
    - -0.8345
    - 0.4738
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
    value: 1257.0
    range:
    - 200.0
    - 20000.0
  stop_damping:
    value: 0.163
    range:
    - 0.0
    - 200.0
  exchange_requires_airborne:
    value: true
    choices:
    - false
    - true
  min_step_time:
    value: 0.4
    range:
    - 0.0
    - 0.5
  initial_free_hip:
    value: 0.292
    range:
    - 0.0
    - 0.4
  initial_free_knee:
    value: -0.3546
    range:
    - -0.8
    - 0.0
  initial_free_ankle:
    value: 0.3979
    range:
    - -0.4
    - 0.4
  initial_lean:
    value: -0.0328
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
