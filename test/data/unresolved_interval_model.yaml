# searchS evaluation 14 (biped search from searchC's best): case 5 at t = 20.26 s has an interval of one sampling period that the fixed step does not resolve (error estimate 21 rad/s): the energy books jump by -85 J and the run ends as a simulator failure at the 21 s check; with the step-size control (simulation.substep_tolerance) it walks on. Used by test_step_size_control.py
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
    value: 0.2514338205526745
    range:
    - 0.22
    - 0.28
  ankle_offset:
    value: 0.05897115447527197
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
    value: 0.19884089330176638
    range:
    - -0.1
    - 0.5
  psi_axes:
    value: world_parallel
    choices:
    - world_parallel
    - head_fixed
  psi_reference_slide_time:
    value: 0.3913631622203003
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
    value: 0.07188076801739002
    range:
    - -0.1
    - 0.1
  knee_flexion_stop:
    value: null
    range:
    - -2.6
    - -0.8
  tiptoe_stop:
    value: 1.3219623462706276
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
    - -0.8550508183859826
    - 0.40273949423583955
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
    value: 695.6252188501616
    range:
    - 200.0
    - 20000.0
  stop_damping:
    value: 0.08985205059036273
    range:
    - 0.0
    - 200.0
  exchange_requires_airborne:
    value: true
    choices:
    - false
    - true
  min_step_time:
    value: 0.10867826420109093
    range:
    - 0.0
    - 0.5
  initial_free_hip:
    value: 0.3301303551306958
    range:
    - 0.0
    - 0.4
  initial_free_knee:
    value: -0.4210516134916515
    range:
    - -0.8
    - 0.0
  initial_free_ankle:
    value: 0.39567592320749
    range:
    - -0.4
    - 0.4
  initial_lean:
    value: -0.044647250245563784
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
