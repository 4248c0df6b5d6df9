# optivib kinematic model: a 6-DOF hydraulic crane with a spherical wrist, with the
# STRUCTURE of Maekinen et al., "Redundancy-based visual tool center point pose estimation
# for long-reach manipulators", Table I and Eq. 1-2 (HIAB 033 lorry crane, rotation / lift /
# tilt, plus a 3-DOF spherical wrist; standard D-H, T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)).
#
# !!! EXAMPLE VALUES !!!  The paper gives the D-H parameters only symbolically (a1, a2, d1,
# d3, d4, d6; its kinematically calibrated values are not published).  Every length and
# joint limit below is an invented, plausible EXAMPLE for a crane of ~5 m reach; it is NOT
# the real crane.  Copy this file and put in your machine's calibrated values.
#
# Table I lists the tilt joint's a as "a_1"; we read it as a separate length (a3 here).
# Tilt theta = theta3 + pi/2 -> theta_offset 90.  The TCP is the wrist flange (d6); tool = identity.
name: crane-6dof
description: >-
  6-DOF crane + spherical wrist, D-H structure of Maekinen et al. Table I; ALL LENGTHS AND
  LIMITS ARE EXAMPLE VALUES (the paper's are symbolic), not a real machine.
convention: standard
world_frame: crane_base
units: {length: m, angle: deg}
base:                                 # world <- frame 0 (here: identity, written out as an example)
  translation: [0, 0, 0]
  rpy_deg: [0, 0, 0]
links:
  #  name      type      theta_offset  d (m)       a (m)       alpha (deg)  limits (deg)   EXAMPLE values
  - {name: rotation, type: revolute, theta_offset: 0,  d: 1.60, a: 0.25, alpha: 90,  limits: [-170, 170]}
  - {name: lift,     type: revolute, theta_offset: 0,  d: 0.0,  a: 2.60, alpha: 0,   limits: [-20, 80]}
  - {name: tilt,     type: revolute, theta_offset: 90, d: 0.10, a: 0.30, alpha: 90,  limits: [-150, 10]}
  - {name: wrist1,   type: revolute, theta_offset: 0,  d: 1.90, a: 0.0,  alpha: 90,  limits: [-180, 180]}
  - {name: wrist2,   type: revolute, theta_offset: 0,  d: 0.0,  a: 0.0,  alpha: -90, limits: [-110, 110]}
  - {name: wrist3,   type: revolute, theta_offset: 0,  d: 0.30, a: 0.0,  alpha: 0,   limits: [-180, 180]}
