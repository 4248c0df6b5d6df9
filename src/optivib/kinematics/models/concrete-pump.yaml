# optivib kinematic model: the 4-joint concrete-pump boom of Yang et al.,
# "vision-based vibration measurement of a hydraulic manipulator", Section 4.3,
# Table 1 (D-H parameters) and Eq. 9 (closed-form TCP position).
#
# Standard D-H, T_i = Rz(phi_i) Tz(d_i) Tx(a_i) Rx(alpha_i).  Frame 0: z up along the
# slewing axis (phi0), origin on that axis at the height d0 = 2100 mm below the first
# boom hinge.  The TCP is the tip of the last arm section (end of a3); tool = identity.
# Joint values are the encoder angles phi0..phi3 (columns of the same names).
name: concrete-pump
description: >-
  Concrete-pump boom, Yang et al. Table 1 (d0 = 2100 mm, a0 = 0, a1 = 5500,
  a2 = 3750, a3 = 3700 mm, alpha0 = 90 deg); TCP = tip of the third arm section (Eq. 9).
convention: standard
world_frame: pump_base
units: {length: mm, angle: deg}
links:
  - {name: phi0, type: revolute, theta_offset: 0, d: 2100, a: 0,    alpha: 90, limits: [-90, 90]}   # slewing
  - {name: phi1, type: revolute, theta_offset: 0, d: 0,    a: 5500, alpha: 0,  limits: [0, 88]}     # arm 1 luffing
  - {name: phi2, type: revolute, theta_offset: 0, d: 0,    a: 3750, alpha: 0,  limits: [-180, 0]}   # arm 2
  - {name: phi3, type: revolute, theta_offset: 0, d: 0,    a: 3700, alpha: 0,  limits: [-60, 180]}  # arm 3
