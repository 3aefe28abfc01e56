"""Where a track's penetration sits on the hand; prints ONE JSON object.

    python bench/pd_parts.py --data DIR --tracks gt,v2_noisy_gdp [--split test] [--every 4]

For every ``--every``-th sequence of the split (id order) and each named track, the evaluation's
hand points (the posed hand Gaussian centres, ``gshoi.eval.metrics.hand_points``) are scored
against the object's mesh SDF as PD is (``gshoi evaluate``), and every (frame, point) pair
inside the object is charged to the MANO joint that skins that point most. Per joint: the
share of the inside pairs and their mean depth (mm), and the share of PD's depth sum. GDP only
re-bends the fingers' flexion, so depth on the palm (``wrist``) and the thumb's first bone is
out of its reach: this measures how much of PD that is.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--tracks", default="gt", help="comma-separated track names")
    p.add_argument("--split", default="test")
    p.add_argument("--every", type=int, default=1, help="every K-th sequence of the split (id order)")
    p.add_argument("--out")
    a = p.parse_args()

    import numpy as np
    from tqdm import tqdm

    from gshoi.data.dataset import Dataset, check_name
    from gshoi.eval.dataset import hand_gaussians_for
    from gshoi.eval.metrics import hand_points, penetration_depth
    from gshoi.hand.topology import MANO_JOINT_NAMES
    from gshoi.mesh import signed_distance
    from gshoi.versions import emit_report

    names = [check_name(n.strip(), "--tracks") for n in a.tracks.split(",") if n.strip()]
    ds = Dataset.open(a.data)
    sids = ds.sequences(a.split, every=a.every)
    hands: dict[str, tuple] = {}
    depth_sum = {n: np.zeros(len(MANO_JOINT_NAMES)) for n in names}
    inside = {n: np.zeros(len(MANO_JOINT_NAMES), dtype=np.int64) for n in names}
    pd_seq: dict[str, list[float]] = {n: [] for n in names}
    t0 = time.perf_counter()
    for sid in tqdm(sids, desc=f"{a.split}", unit="seq"):
        mesh = ds.object_mesh(ds.object_of(sid))
        verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        for n in names:
            track = ds.load_track(sid, n)
            if track.side not in hands:  # the hand's points and the joint that skins each most [N]
                hg = hand_gaussians_for(track.side)
                hands[track.side] = hg, hg.weights.detach().cpu().numpy().argmax(1)
            hg, part = hands[track.side]
            pts = hand_points(track, hg)  # [F, N, 3]
            sdf = signed_distance(pts.reshape(-1, 3), verts, faces).reshape(pts.shape[:2])
            pd_seq[n].append(penetration_depth(sdf)["pd_mean_mm"])
            d = np.clip(-sdf, 0.0, None)
            for j in range(len(MANO_JOINT_NAMES)):
                dj = d[:, part == j]
                inside[n][j] += int((dj > 0).sum())
                depth_sum[n][j] += float(dj.sum())
    out = {}
    for n in names:
        tot_in, tot_d = max(int(inside[n].sum()), 1), max(float(depth_sum[n].sum()), 1e-30)
        out[n] = {
            "pd_mean_mm_over_sequences": round(float(np.mean(pd_seq[n])), 3),
            "inside_pairs": int(inside[n].sum()),
            "parts": {
                MANO_JOINT_NAMES[j]: {
                    "inside_share": round(int(inside[n][j]) / tot_in, 3),
                    "depth_share": round(float(depth_sum[n][j]) / tot_d, 3),
                    "mean_depth_mm": round(1e3 * float(depth_sum[n][j]) / max(int(inside[n][j]), 1), 3),
                }
                for j in range(len(MANO_JOINT_NAMES))
                if inside[n][j]
            },
        }
    result = {
        "benchmark": "penetration per hand part (inside pairs charged to their main skinning joint)",
        "data": a.data, "split": a.split, "every": a.every, "sequences": len(sids), "tracks": out,
        "seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip
    emit_report(result, a.out)


if __name__ == "__main__":
    main()
