"""Camera / instrument motion compensation with static reference targets."""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from .._errors import OptivibError

__all__ = ["relative_to_references"]


def relative_to_references(tracks_list: Sequence, reference_names: Sequence[str]) -> list:
    """Displacements of every target relative to static reference targets, sigma propagated.

    A camera (or total-station telescope) that shakes, drifts or is turned
    moves every target in the image alike; a target fixed to stable ground
    sees only that motion.  With references ``r = 1..k`` the compensated
    displacement of a target is ``d - mean_r(d_r)`` and, the references'
    errors being independent of the target's, its covariance is
    ``C + sum_r(C_r) / k^2``.  A sample is valid only where the target and
    all references are (else reason ``reference_invalid``).

    The model is a common image translation, which is what a small rotation
    of a long-focus camera produces (an image-assisted total station's
    telescope: Hz/V changes of a few arc seconds).  A roll about the line of
    sight or a change of scale is not removed; keep the references near the
    targets to keep that residual small.

    Parameters
    ----------
    tracks_list : sequence of Tracks
        All tracked targets of one recording (same frames).
    reference_names : sequence of str
        Names of the static reference targets (``--reference``).

    Returns
    -------
    list of Tracks
        One per target, in the input order: the references unchanged, every
        other target compensated (its ``settings["compensated_by"]`` lists the
        references).  The compensated positions (``ref + d``) are the target's
        positions as the reference frame would have seen them.
    """
    from .._reason import Reason

    names = [t.target for t in tracks_list]
    refs = list(dict.fromkeys(reference_names))
    missing = [r for r in refs if r not in names]
    if missing:
        raise OptivibError(f"--reference {', '.join(missing)}: no such target (tracked: {', '.join(names)})")
    if not refs:
        return list(tracks_list)
    if len(refs) == len(names):
        raise OptivibError("--reference: every target is a reference; leave at least one target to measure")
    ref_tracks = [tracks_list[names.index(r)] for r in refs]
    n = ref_tracks[0].n_frames
    for t in tracks_list:
        if t.n_frames != n or not np.array_equal(t.frame, ref_tracks[0].frame):
            raise OptivibError(f"target {t.target}: frames differ from reference {refs[0]}'s")
    k = len(refs)
    ref_ok = np.all([r.target_valid for r in ref_tracks], axis=0)
    d_ref = np.mean([r.target_dxy_px for r in ref_tracks], axis=0)
    cov_ref = np.sum([r.target_cov_px2 for r in ref_tracks], axis=0) / k ** 2
    out = []
    for t in tracks_list:
        if t.target in refs:
            out.append(t)
            continue
        valid = t.target_valid & ref_ok
        reason = np.where(t.target_valid & ~ref_ok, int(Reason.REFERENCE_INVALID), t.target_reason).astype(np.int8)
        dxy = np.where(valid[:, None], t.target_dxy_px - d_ref, np.nan)
        cov = np.where(valid[:, None, None], t.target_cov_px2 + cov_ref, np.nan)
        # points: each point's own sigma plus the references' (isotropic per coordinate)
        ref_var = np.trace(cov_ref, axis1=1, axis2=2) / 2.0
        pvalid = t.point_valid & ref_ok[:, None]
        preason = np.where(t.point_valid & ~ref_ok[:, None], int(Reason.REFERENCE_INVALID),
                           t.point_reason).astype(np.int8)
        pdxy = np.where(pvalid[..., None], t.point_dxy_px - d_ref[:, None, :], np.nan)
        psig = np.where(pvalid, np.sqrt(t.point_sigma_px ** 2 + ref_var[:, None]), np.nan)
        settings = dict(t.settings, compensated_by=refs, compensation="translation: mean of the references")
        out.append(dataclasses.replace(t, target_dxy_px=dxy, target_cov_px2=cov, target_valid=valid,
                                       target_reason=reason, point_dxy_px=pdxy, point_sigma_px=psig,
                                       point_valid=pvalid, point_reason=preason, settings=settings))
    return out
