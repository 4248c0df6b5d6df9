"""D-H forward kinematics (optivib.kinematics) against independent ground truth.

Ground truths used here, none of them the code under test:

* Yang et al. Eq. 9, the closed-form TCP position of the concrete-pump boom
  (``concrete_pump_closed_form`` is a 5-line transcription of the equation,
  not D-H matrices);
* hand-derived closed forms of small chains (prismatic, base/tool);
* a naive per-sample product of explicit 4x4 D-H matrices, written out in
  this file from the textbook definitions of both conventions;
* composition of scipy ``Rotation`` objects for the 6-DOF crane.

Tolerances: every quantity is a float64 sum of at most ~30 products of
lengths <= 15 m with numbers <= 1, so rounding is of order
30 * 15 m * 2.2e-16 ~ 1e-13 m.  1e-9 m (the acceptance bound) and the 1e-12
used elsewhere leave >= 10x margin for rounding while any wrong parameter, axis or
order of the elementary transforms shows up at the mm / mrad level.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from optivib import OptivibError
from optivib.kinematics import LIMIT_TOL, Chain, Link, Poses, concrete_pump_closed_form, load_model

DEG = math.pi / 180.0


def random_within(chain: Chain, n: int, seed: int) -> np.ndarray:
    lim = chain.limits
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -math.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], math.pi)
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, chain.n_joints))


# --- independent reference: explicit 4x4 matrices, one sample at a time --------------------------

def rz(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def rx(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def tz(d):
    T = np.eye(4)
    T[2, 3] = d
    return T


def tx(a):
    T = np.eye(4)
    T[0, 3] = a
    return T


def naive_fk(chain: Chain, q: np.ndarray) -> np.ndarray:
    out = []
    for row in np.atleast_2d(q):
        T = chain.base.copy()
        for lk, qi in zip(chain.links, row):
            theta = lk.theta_offset_rad + (qi if lk.kind == "revolute" else 0.0)
            d = lk.d_m + (qi if lk.kind == "prismatic" else 0.0)
            if chain.convention == "standard":
                T = T @ rz(theta) @ tz(d) @ tx(lk.a_m) @ rx(lk.alpha_rad)
            else:  # Craig: Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i)
                T = T @ rx(lk.alpha_rad) @ tx(lk.a_m) @ rz(theta) @ tz(d)
        out.append(T @ chain.tool)
    return np.array(out)


def rigid(rpy_deg, t_m) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    T[:3, 3] = t_m
    return T


# --- concrete-pump boom: Yang et al. Table 1 / Eq. 9 ---------------------------------------------

def test_preset_reproduces_table_1():
    boom = Chain.preset("concrete-pump")
    assert boom.joint_names == ("phi0", "phi1", "phi2", "phi3")
    assert boom.convention == "standard"
    assert [lk.d_m for lk in boom.links] == pytest.approx([2.1, 0, 0, 0], abs=1e-15)
    assert [lk.a_m for lk in boom.links] == pytest.approx([0, 5.5, 3.75, 3.7], abs=1e-15)
    assert [lk.alpha_rad for lk in boom.links] == pytest.approx([math.pi / 2, 0, 0, 0], abs=1e-15)
    assert boom.limits / DEG == pytest.approx(np.array([[-90, 90], [0, 88], [-180, 0], [-60, 180]]), abs=1e-12)
    np.testing.assert_array_equal(boom.base, np.eye(4))
    np.testing.assert_array_equal(boom.tool, np.eye(4))


def test_generic_chain_equals_eq9_acceptance():
    """Acceptance: 10^4 random joint samples within the limits, |FK - Eq. 9| <= 1e-9 m."""
    boom = load_model("concrete-pump")
    q = random_within(boom, 10_000, seed=9)
    tcp = boom.fk(q)
    ref = concrete_pump_closed_form(q)
    assert tcp.T.shape == (10_000, 4, 4) and tcp.position_m.shape == (10_000, 3)
    err = np.abs(tcp.position_m - ref).max()
    assert err <= 1e-9, err
    assert tcp.within_limits.all() and not tcp.violations.any()


def test_eq9_a0_enters_inside_the_slewing_factor():
    """Eq. 9 with a0 != 0 (Table 1 has 0): a0 is a radial offset, x = c0 (... + a0)."""
    table = Chain.preset("concrete-pump")
    links = list(table.links)
    links[0] = Link("phi0", "revolute", 0.0, 2.1, 0.35, math.pi / 2, links[0].limits)
    boom = Chain("pump-a0", tuple(links))
    q = random_within(boom, 2000, seed=3)
    ref = concrete_pump_closed_form(q, a0=0.35)
    assert np.abs(boom.fk(q).position_m - ref).max() <= 1e-9
    assert np.abs(table.fk(q).position_m - ref).max() > 0.1  # the test can fail


def test_boom_pitch_equals_xi_and_heading_phi0():
    """Orientation of the last arm section: its x axis (along the arm) is inclined by
    xi = phi1 + phi2 + phi3 in the vertical plane of heading phi0 (Eq. 9), and its z axis is
    the horizontal hinge axis."""
    boom = load_model("concrete-pump")
    q = random_within(boom, 5000, seed=4)
    R = boom.fk(q).rotation_matrix
    x_arm, z_arm = R[:, :, 0], R[:, :, 2]
    c0, s0 = np.cos(q[:, 0]), np.sin(q[:, 0])
    radial = np.stack([c0, s0, np.zeros_like(c0)], axis=1)
    pitch = np.arctan2(x_arm[:, 2], np.einsum("ij,ij->i", x_arm, radial))
    xi = q[:, 1] + q[:, 2] + q[:, 3]
    dxi = np.angle(np.exp(1j * (pitch - xi)))  # wrapped difference
    assert np.abs(dxi).max() < 1e-12
    np.testing.assert_allclose(z_arm, np.stack([s0, -c0, np.zeros_like(c0)], axis=1), atol=1e-12)
    # the x axis has no component across the vertical plane of the boom
    across = np.einsum("ij,ij->i", x_arm, np.stack([-s0, c0, np.zeros_like(c0)], axis=1))
    assert np.abs(across).max() < 1e-12


def test_quaternion_matches_rotation_matrix():
    boom = load_model("concrete-pump")
    tcp = boom.fk(random_within(boom, 500, seed=5))
    quat = tcp.quaternion_xyzw
    assert quat.shape == (500, 4)
    assert (quat[:, 3] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(quat).as_matrix(), tcp.rotation_matrix, atol=1e-12)


def test_single_sample_and_reference_pose():
    boom = load_model("concrete-pump")
    # stretched out horizontally along x: (a1 + a2 + a3, 0, d0)
    tcp = boom.fk([0.0, 0.0, 0.0, 0.0])
    assert len(tcp) == 1
    np.testing.assert_allclose(tcp.position_m, [[12.95, 0.0, 2.1]], atol=1e-12)
    # arm 1 vertical, arms 2 and 3 folded back down: tip at (0, 0, 2.1 + 5.5 - 3.75 - 3.7)
    tcp = boom.fk([[0.3, math.pi / 2, -math.pi, 0.0]])
    np.testing.assert_allclose(tcp.position_m, [[0.0, 0.0, 2.1 + 5.5 - 3.75 - 3.7]], atol=1e-12)


# --- generic chains against naive matrix products -------------------------------------------------

def random_chain(seed: int, convention: str) -> Chain:
    rng = np.random.default_rng(seed)
    kinds = ["revolute", "prismatic", "revolute", "revolute", "prismatic", "revolute"]
    links = tuple(Link(f"j{i}", k, *rng.uniform(-2, 2, 4), limits=None) for i, k in enumerate(kinds))
    return Chain("random", links, convention, base=rigid(rng.uniform(-90, 90, 3), rng.uniform(-1, 1, 3)),
                 tool=rigid(rng.uniform(-90, 90, 3), rng.uniform(-1, 1, 3)))


@pytest.mark.parametrize("convention", ["standard", "modified"])
def test_fk_equals_naive_matrix_product(convention):
    chain = random_chain(11, convention)
    q = np.random.default_rng(12).uniform(-2, 2, size=(50, chain.n_joints))
    np.testing.assert_allclose(chain.fk(q).T, naive_fk(chain, q), rtol=0, atol=1e-12)


def test_frames_are_the_partial_products():
    chain = random_chain(13, "standard")
    q = np.random.default_rng(14).uniform(-2, 2, size=(20, chain.n_joints))
    F = chain.frames(q)
    assert F.shape == (20, chain.n_joints + 1, 4, 4)
    np.testing.assert_allclose(F[:, 0], np.broadcast_to(chain.base, (20, 4, 4)), atol=0)
    for i in range(1, chain.n_joints + 1):
        sub = Chain("sub", chain.links[:i], chain.convention, base=chain.base)
        np.testing.assert_allclose(F[:, i], sub.fk(q[:, :i]).T, atol=1e-12)
    np.testing.assert_allclose(F[:, -1] @ chain.tool, chain.fk(q).T, atol=1e-12)


def standard_to_modified(chain: Chain) -> Chain:
    """The same kinematics in Craig's convention: since Tx(a) Rx(alpha) = Rx(alpha) Tx(a),
    Rz Tz [Tx Rx]_1 Rz Tz [Tx Rx]_2 ... regroups as [Rx Tx]_0 Rz Tz [Rx Tx]_1 Rz Tz ... with
    [Rx Tx]_0 = identity and the last [Tx(a_n) Rx(alpha_n)] moved into the tool."""
    links, prev_a, prev_alpha = [], 0.0, 0.0
    for lk in chain.links:
        links.append(Link(lk.name, lk.kind, lk.theta_offset_rad, lk.d_m, prev_a, prev_alpha, lk.limits))
        prev_a, prev_alpha = lk.a_m, lk.alpha_rad
    tool = tx(prev_a) @ rx(prev_alpha) @ chain.tool
    return Chain(chain.name + "-modified", tuple(links), "modified", base=chain.base, tool=tool,
                 world_frame=chain.world_frame)


@pytest.mark.parametrize("preset", ["concrete-pump", "crane-6dof"])
def test_standard_and_modified_conventions_agree(preset):
    std = Chain.preset(preset)
    mod = standard_to_modified(std)
    assert [lk.a_m for lk in mod.links] != [lk.a_m for lk in std.links]  # really re-parametrised
    q = random_within(std, 2000, seed=21)
    np.testing.assert_allclose(mod.fk(q).T, std.fk(q).T, rtol=0, atol=1e-12)


# --- prismatic joint ----------------------------------------------------------------------------

def test_prismatic_joint_closed_form_and_limits():
    """Slewing column (d = 1 m, alpha = 90 deg) with a telescope (prismatic, d offset 0.5 m):
    z1 = Rz(q1) Rx(90) e_z = (sin q1, -cos q1, 0), so p = (0, 0, 1) + (0.5 + q2) z1."""
    chain = Chain("telescope", (Link("slew", "revolute", 0.0, 1.0, 0.0, math.pi / 2, (-math.pi, math.pi)),
                                Link("ext", "prismatic", 0.0, 0.5, 0.0, 0.0, (0.0, 2.0))))
    rng = np.random.default_rng(31)
    q = np.column_stack([rng.uniform(-math.pi, math.pi, 1000), rng.uniform(-0.5, 2.5, 1000)])
    tcp = chain.fk(q)
    ref = np.column_stack([(0.5 + q[:, 1]) * np.sin(q[:, 0]), -(0.5 + q[:, 1]) * np.cos(q[:, 0]),
                           np.ones(1000)])
    np.testing.assert_allclose(tcp.position_m, ref, rtol=0, atol=1e-12)
    # extension does not rotate the frame
    np.testing.assert_allclose(tcp.rotation_matrix, chain.fk(np.column_stack([q[:, 0], 0 * q[:, 1]])).T[:, :3, :3],
                               atol=1e-15)
    expected = (q[:, 1] < 0.0) | (q[:, 1] > 2.0)
    assert expected.any() and (~expected).any()
    np.testing.assert_array_equal(tcp.violations[:, 1], expected)
    assert not tcp.violations[:, 0].any()
    np.testing.assert_array_equal(tcp.within_limits, ~expected)


# --- base and tool transforms -------------------------------------------------------------------

def test_base_and_tool_transforms():
    boom = Chain.preset("concrete-pump")
    base = rigid([2.0, -3.0, 120.0], [10.0, -4.0, 0.5])  # boom mounted on a truck
    tool = rigid([0.0, 90.0, 0.0], [0.2, 0.0, -0.1])     # end hose
    moved = Chain("moved", boom.links, base=base, tool=tool, world_frame="site")
    q = random_within(boom, 300, seed=41)
    np.testing.assert_allclose(moved.fk(q).T, base @ boom.fk(q).T @ tool, atol=1e-12)
    np.testing.assert_allclose(moved.fk(q).position_m,
                               (base @ boom.fk(q).T @ np.append(tool[:3, 3], 1.0))[:, :3], atol=1e-12)
    np.testing.assert_allclose(moved.frames(q)[:, -1] @ tool, moved.fk(q).T, atol=1e-12)


def test_base_and_tool_from_yaml(tmp_path):
    doc = model_dict()
    doc["base"] = {"translation": [10000.0, -4000.0, 500.0], "rpy_deg": [2.0, -3.0, 120.0]}
    R_tool = Rotation.from_euler("xyz", [10.0, 20.0, 30.0], degrees=True).as_matrix()
    doc["tool"] = {"translation": [200.0, 0.0, -100.0], "matrix": R_tool.round(12).tolist()}
    chain = Chain.from_yaml(write_model(tmp_path, doc))
    np.testing.assert_allclose(chain.base, rigid([2.0, -3.0, 120.0], [10.0, -4.0, 0.5]), atol=1e-15)
    np.testing.assert_allclose(chain.tool, rigid([10.0, 20.0, 30.0], [0.2, 0.0, -0.1]), atol=1e-11)
    np.testing.assert_allclose(chain.tool[:3, :3].T @ chain.tool[:3, :3], np.eye(3), atol=1e-15)  # projected
    q = random_within(chain, 100, seed=42)
    np.testing.assert_allclose(chain.fk(q).T, naive_fk(chain, q), atol=1e-12)


# --- joint-limit flags --------------------------------------------------------------------------

def test_limit_flags_per_sample_and_joint():
    boom = load_model("concrete-pump")
    q = np.deg2rad([[0, 45, -90, 0],     # inside
                    [0, 89, -90, 0],     # phi1 above 88
                    [95, 45, 1, -61],    # phi0, phi2, phi3
                    [0, 88, 0, 180],     # exactly at the limits: not flagged
                    [-90, 0, -180, -60]])
    q[3, 1] += 0.5 * LIMIT_TOL          # a rounding difference of the unit conversion: not flagged
    tcp = boom.fk(q)
    np.testing.assert_array_equal(tcp.violations, [[0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 1, 1], [0, 0, 0, 0],
                                                   [0, 0, 0, 0]])
    np.testing.assert_array_equal(tcp.within_limits, [1, 0, 0, 1, 1])
    assert tcp.violated() == ["", "phi1", "phi0;phi2;phi3", "", ""]
    np.testing.assert_array_equal(boom.violations(q), tcp.violations)
    # flagged, not refused: the pose is still computed
    np.testing.assert_allclose(tcp.position_m, concrete_pump_closed_form(q), atol=1e-12)


def test_nan_joint_gives_nan_pose_not_a_violation():
    boom = load_model("concrete-pump")
    tcp = boom.fk([[0.1, np.nan, -0.5, 0.2], [0.1, 0.2, -0.5, 0.2]])
    assert np.isnan(tcp.T[0, :3]).any() and np.isfinite(tcp.T[1]).all()
    assert np.isnan(tcp.quaternion_xyzw[0]).all() and np.isfinite(tcp.quaternion_xyzw[1]).all()
    assert not tcp.violations.any()


def test_results_are_frozen_and_read_only():
    boom = load_model("concrete-pump")
    tcp = boom.fk(np.zeros(4))
    assert isinstance(tcp, Poses)
    with pytest.raises(AttributeError):
        tcp.T = None
    with pytest.raises(ValueError):
        tcp.T[0, 0, 0] = 2.0
    with pytest.raises(ValueError):
        boom.base[0, 0] = 2.0
    with pytest.raises(AttributeError):
        boom.links[0].a_m = 1.0


def test_bad_joint_array_shape():
    boom = load_model("concrete-pump")
    with pytest.raises(OptivibError, match=r"q: expected shape \(n, 4\) or \(4,\)"):
        boom.fk(np.zeros((3, 5)))
    with pytest.raises(OptivibError, match="q_rad"):
        concrete_pump_closed_form(np.zeros(3))


# --- 6-DOF crane: Mäkinen et al. Table I structure ---------------------------------------------

def test_crane_preset_structure_and_example_label():
    crane = Chain.preset("crane-6dof")
    assert crane.joint_names == ("rotation", "lift", "tilt", "wrist1", "wrist2", "wrist3")
    assert "EXAMPLE" in crane.description
    assert [round(lk.alpha_rad / DEG) for lk in crane.links] == [90, 0, 90, 90, -90, 0]  # Table I
    assert [round(lk.theta_offset_rad / DEG) for lk in crane.links] == [0, 0, 90, 0, 0, 0]  # theta3 + pi/2
    assert crane.links[1].d_m == 0 and crane.links[4].d_m == 0  # Table I zeros
    assert all(lk.a_m == 0 for lk in crane.links[3:])          # spherical wrist


def test_crane_fk_equals_scipy_rotation_composition():
    """Independent composition with scipy Rotations: T_i = Rz(theta) Tz(d) Tx(a) Rx(alpha) is the
    rotation Rz(theta) Rx(alpha) and the translation Rz(theta) [a, 0, d]; accumulate
    p <- p + R_acc (Rz(theta) [a, 0, d]), R_acc <- R_acc Rz(theta) Rx(alpha)."""
    crane = Chain.preset("crane-6dof")
    q = random_within(crane, 3000, seed=51)
    n = q.shape[0]
    R_acc = Rotation.identity(n)
    p = np.zeros((n, 3))
    for i, lk in enumerate(crane.links):
        Rz = Rotation.from_euler("z", (q[:, i] + lk.theta_offset_rad)[:, None])
        Rx = Rotation.from_euler("x", np.full((n, 1), lk.alpha_rad))
        p = p + R_acc.apply(Rz.apply(np.tile([lk.a_m, 0.0, lk.d_m], (n, 1))))
        R_acc = R_acc * Rz * Rx
    tcp = crane.fk(q)
    np.testing.assert_allclose(tcp.position_m, p, rtol=0, atol=1e-12)
    angle = (Rotation.from_quat(tcp.quaternion_xyzw).inv() * R_acc).magnitude()
    assert angle.max() < 1e-10  # rad
    np.testing.assert_allclose(tcp.quaternion_xyzw, R_acc.as_quat(canonical=True), atol=1e-10)
    # reach of the example crane: the wrist flange stays within a1 + a2 + |(a3, d4 + d6)| + |d3| of the column
    reach = np.linalg.norm(p[:, :2], axis=1)
    assert reach.max() <= 0.25 + 2.6 + math.hypot(0.3, 2.2) + 0.1 + 1e-9


# --- YAML model files ---------------------------------------------------------------------------

def model_dict() -> dict:
    return {
        "name": "test-boom",
        "convention": "standard",
        "world_frame": "base",
        "units": {"length": "mm", "angle": "deg"},
        "links": [
            {"name": "phi0", "type": "revolute", "theta_offset": 0, "d": 2100, "a": 0, "alpha": 90,
             "limits": [-90, 90]},
            {"name": "phi1", "type": "revolute", "theta_offset": 0, "d": 0, "a": 5500, "alpha": 0,
             "limits": [0, 88]},
            {"name": "ext", "type": "prismatic", "theta_offset": 0, "d": 100, "a": 0, "alpha": 0,
             "limits": [0, 3000]},
        ],
    }


def write_model(tmp_path, doc, name="model.yaml"):
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return p


def test_yaml_units_and_load_model_path(tmp_path):
    p = write_model(tmp_path, model_dict())
    chain = load_model(p)
    assert chain.name == "test-boom" and chain.joint_names == ("phi0", "phi1", "ext")
    assert chain.links[0].d_m == pytest.approx(2.1) and chain.links[1].a_m == pytest.approx(5.5)
    assert chain.links[2].kind == "prismatic" and chain.links[2].limits == pytest.approx((0.0, 3.0))  # mm -> m
    assert chain.links[1].limits == pytest.approx((0.0, 88 * DEG))                                  # deg -> rad
    doc = model_dict()
    doc["units"] = {"length": "m", "angle": "rad"}
    doc["links"] = [{"name": "j", "type": "revolute", "d": 2.1, "a": 0.5, "alpha": math.pi / 2}]
    one = load_model(write_model(tmp_path, doc, "si.yaml"))
    assert one.links[0].limits is None and one.links[0].theta_offset_rad == 0.0
    assert one.links[0].alpha_rad == pytest.approx(math.pi / 2)


YAML_ERRORS = {
    "missing name": (lambda d: d.pop("name"), "key 'name' missing"),
    "missing links": (lambda d: d.pop("links"), "key 'links' missing"),
    "missing units": (lambda d: d.pop("units"), "key 'units' missing"),
    "missing convention": (lambda d: d.pop("convention"), "key 'convention' missing"),
    "missing d": (lambda d: d["links"][1].pop("d"), "key 'links[1].d' missing"),
    "d not a number": (lambda d: d["links"][1].update(d="5 m"), "key 'links[1].d': expected a finite number"),
    "d a bool": (lambda d: d["links"][0].update(d=True), "key 'links[0].d': expected a finite number"),
    "unknown kind": (lambda d: d["links"][2].update(type="helical"),
                     "key 'links[2].type': 'helical' is not one of revolute, prismatic"),
    "limits lo > hi": (lambda d: d["links"][1].update(limits=[88, 0]),
                       "key 'links[1].limits': [88, 0]: expected lo <= hi"),
    "limits one number": (lambda d: d["links"][1].update(limits=[88]), "key 'links[1].limits': expected [lo, hi]"),
    "unknown key": (lambda d: d["links"][0].update(alfa=90), "unknown key 'links[0].alfa'"),
    "unknown top key": (lambda d: d.update(joints=[]), "unknown key 'joints'"),
    "bad convention": (lambda d: d.update(convention="craig"), "key 'convention': 'craig' is not one of"),
    "bad length unit": (lambda d: d["units"].update(length="cm"), "key 'units.length': 'cm' is not one of mm, m"),
    "duplicate joint": (lambda d: d["links"][1].update(name="phi0"), "joint name 'phi0' used twice"),
    "empty links": (lambda d: d.update(links=[]), "key 'links': expected a non-empty list"),
    "link not a mapping": (lambda d: d["links"].append(5), "links[3]: expected a mapping"),
    "non-orthonormal base": (lambda d: d.update(base={"matrix": [[1, 0, 0], [0, 1, 0.01], [0, 0, 1]]}),
                             "key 'base.matrix': rotation is not orthonormal"),
    "reflection tool": (lambda d: d.update(tool={"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}),
                        "key 'tool.matrix': rotation has determinant -1"),
    "rpy and matrix": (lambda d: d.update(base={"rpy_deg": [0, 0, 0], "matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}),
                       "key 'base': give the rotation as rpy_deg or as matrix, not both"),
    "translation length": (lambda d: d.update(base={"translation": [0, 0]}),
                           "key 'base.translation': expected a list of 3 finite numbers"),
}


@pytest.mark.parametrize("case", list(YAML_ERRORS))
def test_yaml_errors_are_one_line_naming_file_and_key(tmp_path, case):
    mutate, expected = YAML_ERRORS[case]
    doc = model_dict()
    mutate(doc)
    p = write_model(tmp_path, doc)
    with pytest.raises(OptivibError) as info:
        load_model(p)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: "), msg
    assert expected in msg, msg


@pytest.mark.parametrize("text, expected", [
    ("name: [unclosed\n", "not valid YAML"),
    ("- just\n- a list\n", "expected a mapping with keys name, convention, units, links"),
    ("", "expected a mapping"),
])
def test_yaml_syntax_errors(tmp_path, text, expected):
    p = write_model(tmp_path, text)
    with pytest.raises(OptivibError, match=expected) as info:
        Chain.from_yaml(p)
    assert "\n" not in str(info.value) and str(info.value).startswith(str(p))


def test_unknown_model_and_missing_file(tmp_path):
    with pytest.raises(OptivibError, match=r"model 'crane': expected a preset \(concrete-pump, crane-6dof\) or a YAML"):
        load_model("crane")
    with pytest.raises(OptivibError, match="kinematic model file not found"):
        load_model(tmp_path / "nope.yaml")
    with pytest.raises(OptivibError, match="unknown preset"):
        Chain.preset("excavator")


def test_python_construction_checks():
    with pytest.raises(OptivibError, match="kind 'rotary'"):
        Link("j", "rotary")
    with pytest.raises(OptivibError, match="expected lo <= hi"):
        Link("j", "revolute", limits=(1.0, -1.0))
    with pytest.raises(OptivibError, match="convention 'dh'"):
        Chain("c", (Link("j"),), "dh")
    T = np.eye(4)
    T[0, 1] = 0.1
    with pytest.raises(OptivibError, match="base: rotation is not orthonormal"):
        Chain("c", (Link("j"),), base=T)
    with pytest.raises(OptivibError, match="used twice"):
        Chain("c", (Link("j"), Link("j")))
