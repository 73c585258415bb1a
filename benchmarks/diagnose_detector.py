"""Why is each salient trunk missed? A per-stage breakdown of the detector's misses on simulator runs.

For every frame scored, the detector is run with every grouping step kept (``run_detector``); each
salient ground-truth trunk without a correct detection is followed through the stages and assigned
to the first stage that lost it:

    edges: no side        neither side of the trunk has edge pixels (within --tol px) on >= 30 % of its rows
    edges: one side       only one side has ("at the image border": the other side's median u lies within
                          BORDER_PX of the frame's edge, a trunk cut by the image border)
    linking               edge pixels follow both sides, but no linked contour covers >= 30 % of a side
    continuity / pruning / proximity / trimming
                          a side contour covered the side after the previous step but not after this one
    symmetry: <reason>    both sides have a contour after proximity (the best-covering one per side);
                          the pair fails: "geometry: <constraint>" (symbolic rules / constraints 1-7 of
                          2.7.5.1), "colour check" (fraction of region pixels below 0.4; with
                          SymmetryParams.extra_models their colours count too when the masks accept,
                          color_check_fraction, as group_symmetry), "masks" (tables
                          2.5-2.7), or "selection" (passes all, but not selected / not its set's
                          representative pair)
    choice                a symmetric pair covers the trunk (overlap >= 0.5) but trunk choice dropped it
    assignment            a chosen trunk covers it but the Hungarian assignment gave it to another trunk

Correct detections are split into clean / noisy with the signed base error (v: positive = below the
true base) as fractions of the trunk width, and false alarms are counted.

    .venv/bin/python benchmarks/diagnose_detector.py --runs /tmp/ts_tune/forest_s1,/tmp/ts_tune/park_s1 --step 4
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

from landmarks._detector import DetectorParams, Trunk, run_detector  # noqa: E402
from landmarks._evaluate import EvalParams, evaluate_frame, overlap_matrix  # noqa: E402
from landmarks._pair_measures import ExtendedTable, contour_features, pair_measures  # noqa: E402
from landmarks._symmetry import SymmetryParams  # noqa: E402
from landmarks._symmetry_checks import (_color_fraction, _color_fraction_rows, _extra_models,  # noqa: E402
                                        tree_row_counts, trunk_region, verify_pair)

MIN_COVER = 0.3  # fraction of the trunk's rows a side must be followed on
BORDER_PX = 2  # a side whose median u is this close to the image border is the frame's edge (pixels)


def _sides(mask: np.ndarray, tid: int):
    """Rows of the trunk and its left / right extent per row (working pixels)."""
    ys, xs = np.nonzero(mask == tid + 1)
    rows = np.unique(ys)
    lo = np.full(rows.size, np.inf)
    hi = np.full(rows.size, -np.inf)
    idx = np.searchsorted(rows, ys)
    np.minimum.at(lo, idx, xs)
    np.maximum.at(hi, idx, xs)
    return rows, lo, hi + 1.0  # the right side is the boundary after the last trunk pixel


def _edge_cover(edges: np.ndarray, rows, lo, hi, tol: int):
    """Fraction of rows with an edge pixel within tol of the left / right side."""
    W = edges.shape[1]
    out = []
    for side in (lo, hi):
        hit = 0
        for r, u in zip(rows, side):
            a, b = int(max(0, np.floor(u - tol))), int(min(W, np.ceil(u + tol) + 1))
            hit += bool(edges[r, a:b].any())
        out.append(hit / max(len(rows), 1))
    return out


def _contour_cover(contours, rows, lo, hi, tol: float):
    """Best single-contour coverage (fraction of rows) of each side, and that contour's index."""
    best = [(0.0, -1), (0.0, -1)]
    rset = {int(r): k for k, r in enumerate(rows)}
    for ci, c in enumerate(contours):
        v = np.round(c[:, 1]).astype(int)
        k = np.array([rset.get(int(x), -1) for x in v])
        ok = k >= 0
        if not ok.any():
            continue
        for s, side in enumerate((lo, hi)):
            near = ok.copy()
            near[ok] = np.abs(c[ok, 0] - side[k[ok]]) <= tol
            frac = np.unique(k[near]).size / len(rows)
            if frac > best[s][0]:
                best[s] = (frac, ci)
    return best


def _pair_measures(L: np.ndarray, R: np.ndarray, p: SymmetryParams) -> dict:
    """The attributes of the pair (L left, R right) (``landmarks._pair_measures.pair_measures``)."""
    cs = [L, R]
    _, m = pair_measures(cs, np.array([0]), np.array([1]), contour_features(cs, p.end_fit), ExtendedTable(cs), p)
    return {k: v[0].item() for k, v in m.items()}


def color_check_fraction(left, right, cdm: np.ndarray, params: "SymmetryParams | None" = None,
                         rgb: np.ndarray | None = None, color_model=None) -> float:
    """The tree-coloured fraction of a pair's region (2.7.5.2) with ``extra_models``.

    Parameters
    ----------
    left, right : ndarray (n, 2)
        The two side contours (u, v), working resolution.
    cdm : ndarray (H, W)
        Colour distance map.
    params : SymmetryParams, optional
        ``color_threshold``, ``color_fraction``, ``extra_models`` and ``extra_sigma`` are used.
    rgb : ndarray (H, W, 3) float in [0, 1], optional
        The image; without it (or with ``extra_models=()``) the thesis's fraction is returned.
    color_model : ColorModel, optional
        The model ``cdm`` was computed with (skipped among ``extra_models``, as in
        ``group_symmetry``).

    Returns
    -------
    float
        f = n(cdm < t) / n over the region's n pixels; when f is below
        ``color_fraction`` and extra models apply, f + n(cdm >= t and d_M < extra_sigma) / n, d_M the
        Mahalanobis distance (Eq. 2.7-2.8) to the nearest extra component. As
        ``group_symmetry``'s recount (which recounts only pairs whose edge masks accept: that
        test is the caller's), on the pixels of this one region.
    """
    from landmarks._color import mahalanobis_min

    p = params or SymmetryParams()
    if cdm.ndim != 2:
        raise ValueError(f"cdm: expected an (H, W) colour distance map, got shape {cdm.shape}")
    if rgb is not None and rgb.shape[:2] != cdm.shape:
        raise ValueError(f"rgb: expected the shape of cdm {cdm.shape} + (3,), got {rgb.shape}")
    rows, ul, ur = trunk_region(left, right, cdm.shape)
    frac = _color_fraction_rows(rows, ul, ur, tree_row_counts(cdm, p.color_threshold))
    if frac >= p.color_fraction or rgb is None or not p.extra_models or rows.size == 0:
        return frac
    models = _extra_models(p.extra_models, color_model)
    if not models:
        return frac
    W = cdm.shape[1]
    a = np.clip(np.ceil(ul), 0, W - 1).astype(np.int64)  # columns a .. b, as _color_fraction_rows
    b = np.clip(np.floor(ur), 0, W - 1).astype(np.int64)
    ok = b >= a
    rr, a, b = rows[ok], a[ok], b[ok]
    n = int((b - a + 1).sum())
    if n == 0:
        return frac
    vv = np.repeat(rr, b - a + 1)
    uu = np.arange(n) - np.repeat(np.cumsum(b - a + 1) - (b - a + 1), b - a + 1) + np.repeat(a, b - a + 1)
    sel = cdm[vv, uu] >= p.color_threshold  # not tree-coloured by the map
    if not sel.any():
        return frac
    c = np.asarray(rgb, np.float32)[vv[sel], uu[sel]] * np.float32(255.0)
    d = mahalanobis_min(c, models[0])
    for m in models[1:]:
        d = np.minimum(d, mahalanobis_min(c, m))  # Eq. 2.7: the nearest component of any extra model
    return frac + float(np.count_nonzero(d < p.extra_sigma)) / n


def _geometry_reason(m: dict, p: SymmetryParams) -> str | None:
    longer, shorter = max(m["l1"], m["l2"]), min(m["l1"], m["l2"])
    checks = [
        ("separated", not m["separated"]),
        ("junction not L", m["junction_L"]),
        ("1 opening angle", m["theta_oa"] < p.max_opening),
        ("2 axis segment", m["Ss"] > p.min_axis_segment),
        ("3 distance", m["d_d"] > p.min_distance),
        ("4 longer < 30 px", longer > p.min_longer),
        ("5 length ratio", shorter >= p.min_length_ratio * longer),
        ("6 projection", min(m["proj1"], m["proj2"]) >= p.min_projection),
        ("7 aspect", m["d_d"] > 0 and m["L_s"] / m["d_d"] > p.min_aspect),
    ]
    for name, ok in checks:
        if not ok:
            return "geometry: " + name
    return None


def diagnose_frame(img, mask, labels, method, params, color_model, tol, counts, extra):
    s = run_detector(img, method=method, color_model=color_model, params=params)
    if s.scale != (1.0, 1.0):
        raise ValueError("diagnose_detector: runs must be at the working resolution (640 px wide)")
    res = evaluate_frame(s.trunks, mask, labels)
    info = {int(t["tree_id"]): t for t in labels["trunks"]}
    for d, tid in enumerate(res.assigned):
        if tid >= 0 and info[tid].get("salient"):
            k = info[tid]
            b = np.asarray(s.trunks[d].base) - np.asarray(k["base_uv"])
            extra["dv"].append(b[1] / k["width_px"])
            extra["dv_px"].append(b[1])
            extra["du"].append(b[0] / k["width_px"])
    counts["correct"] += res.C
    counts["clean"] += res.clean
    counts["false alarm"] += res.F
    hit = {t for t in res.assigned if t >= 0}
    p = params or DetectorParams()
    sym = p.symmetry
    if method == "asmar":
        sym = SymmetryParams(**{**sym.__dict__, "use_color": False, "use_masks": False})
    st = s.stages
    cdm = st.cdm if st is not None else None
    mi = st.mask_intensity if st is not None else None
    mc = st.mask_cdm if st is not None else None
    for tid, k in info.items():
        if not k.get("salient") or tid in hit:
            continue
        counts["missed"] += 1
        extra["missed_width"].append(k["width_px"])
        ids = [tid]

        def covered(pairs):
            if not pairs:
                return False
            ts = [q if isinstance(q, Trunk) else Trunk.from_pair(q) for q in pairs]
            return overlap_matrix(ts, mask, ids, EvalParams()).max() >= 0.5

        if covered(s.work_trunks):
            ts = s.work_trunks
            ov = overlap_matrix(ts, mask, ids, EvalParams())[:, 0]
            wide = max(ts[int(q)].width for q in np.flatnonzero(ov >= 0.5)) > 1.5 * k["width_px"]
            counts["assignment" + (" (detection > 1.5 x wider)" if wide else "")] += 1
            continue
        if covered(s.symmetric):
            counts["choice"] += 1
            continue
        rows, lo, hi = _sides(mask, tid)
        if rows.size == 0:
            counts["not in mask"] += 1
            continue
        ec = _edge_cover(s.edges, rows, lo, hi, tol)
        if max(ec) < MIN_COVER:
            counts["edges: no side"] += 1
            continue
        if min(ec) < MIN_COVER:
            weak = lo if ec[0] < ec[1] else hi
            W = s.edges.shape[1]
            at_border = np.median(np.minimum(weak, W - weak)) <= BORDER_PX
            counts["edges: one side" + (" (at the image border)" if at_border else "")] += 1
            continue
        stage_lost = None
        best = None
        for name, cs in (("linking", s.linked), ("continuity", s.continuity), ("pruning", s.pruned),
                         ("proximity", s.untrimmed), ("trimming", s.proximity)):
            best = _contour_cover(cs, rows, lo, hi, tol)
            if min(best[0][0], best[1][0]) < MIN_COVER:
                stage_lost = name
                break
        if stage_lost:
            counts[stage_lost] += 1
            continue
        L, R = s.proximity[best[0][1]], s.proximity[best[1][1]]
        if best[0][1] == best[1][1]:
            counts["symmetry: one contour on both sides"] += 1
            continue
        m = _pair_measures(L, R, sym)
        reason = _geometry_reason(m, sym)
        frac = None
        if reason is None and sym.use_color:
            frac = _color_fraction(L, R, tree_row_counts(cdm, sym.color_threshold))
            if frac < sym.color_fraction and sym.extra_models and sym.use_masks and \
                    verify_pair(L, R, cdm, mi, mc, sym, fraction=lambda: 1.0):
                # the masks accept: group_symmetry recounts with the extra colours
                frac = color_check_fraction(L, R, cdm, sym, s.work_image, color_model)
            if frac < sym.color_fraction:
                reason = "colour check"
                extra["colour_fraction"].append(frac)
        if reason is None and not verify_pair(L, R, cdm, mi, mc, sym, fraction=None if frac is None else lambda: frac):
            reason = "masks (tables 2.5-2.7)"
        if reason is None:
            # selected but not its equivalence set's representative, or a stronger partner?
            from landmarks._symmetry import group_symmetry

            allp = group_symmetry(s.proximity, cdm, mi, mc, SymmetryParams(**{**sym.__dict__, "one_per_set": False}))
            key = (best[0][1], best[1][1])
            rep = any((q.left_id, q.right_id) == key for q in allp)
            reason = "selection: mutual maximum, not its set's representative" if rep else \
                "selection: a stronger partner (not within 1/10 / not mutual)"
        counts["symmetry: " + reason] += 1


def _params_from(spec: str) -> DetectorParams | None:
    """DetectorParams with the fields of ``spec`` ("part.field=value,..." or "field=value") changed."""
    import ast
    from dataclasses import replace

    if not spec:
        return None
    p = DetectorParams()
    for item in spec.split(","):
        key, _, val = item.partition("=")
        if not _:
            raise ValueError(f"--set: expected part.field=value, got {item!r}")
        v = ast.literal_eval(val)
        if "." in key:
            part, name = key.split(".", 1)
            p = replace(p, **{part: replace(getattr(p, part), **{name: v})})
        else:
            p = replace(p, **{key: v})
    return p


def main(argv=None) -> int:
    import sim
    from landmarks._color import ColorModel

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", required=True, help="comma-separated run directories")
    ap.add_argument("--step", type=int, default=4)
    ap.add_argument("--method", default="edgeflow")
    ap.add_argument("--tol", type=int, default=2, help="side-following tolerance (px)")
    ap.add_argument("--color-model", default=None,
                    help="colour model JSON (default: the scene's packaged model, as evaluate_detector_run)")
    ap.add_argument("--set", default="", help="detector parameters to change, comma-separated "
                    "dataclass.field=value (Python literals), e.g. symmetry.border_sides=False,choice.min_overlap=0")
    a = ap.parse_args(argv)
    params = _params_from(a.set)
    cm0 = ColorModel.load(a.color_model) if a.color_model else None
    order = ["edges: no side", "edges: one side", "edges: one side (at the image border)", "linking", "continuity", "pruning", "proximity", "trimming"]
    for rd in a.runs.split(","):
        run = sim.read_run(rd)
        # as evaluate_detector_run: the scene's packaged colour model (lowcontrast) unless --color-model is given
        cm = cm0 if cm0 is not None else ColorModel.for_scene(run.scene)
        counts = collections.Counter()
        extra = collections.defaultdict(list)
        for i in range(0, run.n_frames, a.step):
            diagnose_frame(run.frame(i), run.mask(i), run.labels(i), a.method, params, cm, a.tol, counts, extra)
        n = counts["correct"] + counts["missed"]
        print(f"\n{Path(rd).name} ({a.method}, every {a.step}th frame): N {n}, correct {counts['correct']} "
              f"({counts['correct'] / max(n, 1):.1%}), clean {counts['clean']}, false alarms {counts['false alarm']}")
        keys = order + sorted(k for k in counts if k.startswith("symmetry")) + ["choice", "assignment", "assignment (detection > 1.5 x wider)", "not in mask"]
        for k in keys:
            if counts[k]:
                print(f"  missed at {k:45s} {counts[k]:4d}  ({counts[k] / max(counts['missed'], 1):.0%} of misses)")
        if extra["dv"]:
            dv = np.asarray(extra["dv"])
            print("  base error v / width: median %.2f, quartiles %.2f %.2f, 10-90 %% %.2f %.2f; |du| / width median %.2f;"
                  " v error px median %.1f" % (np.median(dv), *np.percentile(dv, [25, 75]), *np.percentile(dv, [10, 90]),
                                               np.median(np.abs(extra["du"])), np.median(extra["dv_px"])))
        if extra["missed_width"]:
            print("  missed trunks' width px: median %.1f" % np.median(extra["missed_width"]))
        if extra["colour_fraction"]:
            print("  colour-check failures: region fraction median %.2f" % np.median(extra["colour_fraction"]))
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
