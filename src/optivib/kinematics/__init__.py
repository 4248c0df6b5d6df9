"""Forward kinematics of serial manipulators (Denavit-Hartenberg): the rigid TCP pose from joint encoders.

A :class:`Chain` of :class:`Link` s, read from a YAML model file
(:func:`load_model`, format in :mod:`optivib.kinematics._dh`) or one of the
presets:

* ``"concrete-pump"``: the 4-joint concrete-pump boom of Yang et al.,
  Table 1 (joints ``phi0..phi3``); :func:`concrete_pump_closed_form` is
  their Eq. 9;
* ``"crane-6dof"``: a 6-DOF crane with a spherical wrist with the D-H
  structure of Mäkinen et al., Table I (joints ``rotation, lift, tilt,
  wrist1..3``).  Its lengths and limits are EXAMPLE values (the paper's
  are symbolic), not a real machine.

:meth:`Chain.fk` maps joint values ``(n, n_joints)`` (rad / m) to the TCP
:class:`Poses` (``T``, ``position_m``, ``quaternion_xyzw``) and flags
joint-limit violations per sample and joint (not an error);
:meth:`Chain.frames` gives every link frame (e.g. for an IMU on a link).
Both are vectorised over samples.

>>> import numpy as np
>>> from optivib.kinematics import load_model
>>> boom = load_model("concrete-pump")
>>> tcp = boom.fk(np.deg2rad([[30.0, 45.0, -60.0, 10.0]]))
>>> np.round(tcp.position_m, 4)
array([[9.6971, 5.5986, 4.696 ]])
"""

from ._dh import (LIMIT_TOL, PRESETS, Chain, Link, Poses, concrete_pump_closed_form, load_model)
from ._reference import ReferenceTCP, reference_tcp

__all__ = ["Chain", "Link", "Poses", "load_model", "concrete_pump_closed_form", "PRESETS", "LIMIT_TOL",
           "ReferenceTCP", "reference_tcp"]
