"""Learning curve: test MPJPE against the share of training sequences; writes a PNG and JSON.

    python bench/learning_curve.py --point FRACTION:SEQUENCES:NAME=TABLE.json [--point ...] \
        --out docs/img/learning_curve.png

Each ``TABLE.json`` is the output of ``bench/denoise_table.py`` for a checkpoint trained with
``gshoi train --train-fraction FRACTION`` (``SEQUENCES``: how many training sequences that was;
``NAME``: the checkpoint's name in that table), all on the same test split. Plotted per point:
the network's joints alone and the full denoiser (fit + GDP), beside the input and the low-pass
baseline of the same table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--point", action="append", required=True, help="FRACTION:SEQUENCES:NAME=TABLE.json")
    p.add_argument("--out", required=True, help="PNG path (the JSON goes beside it)")
    a = p.parse_args()
    pts = []
    for spec in a.point:
        head, _, path = spec.partition("=")
        frac, n, name = head.split(":")
        table = json.loads(Path(path).read_text())
        m = table["mpjpe_mm"]
        pts.append({
            "fraction": float(frac), "sequences": int(n), "source": table["source"],
            "network": m[f"{name}: network joints"], "full": m[f"{name}: + fit + GDP"], "model": name,
            "input": m["input"], "lowpass": m["lowpass + fit + GDP"],
        })  # fmt: skip
    pts.sort(key=lambda r: r["fraction"])
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
    x = [r["sequences"] for r in pts]
    ax.plot(x, [r["network"] for r in pts], "o-", label="network joints (before the fit)")
    ax.plot(x, [r["full"] for r in pts], "s-", label="denoiser (+ fit + GDP)")
    ax.axhline(pts[-1]["input"], color="grey", ls=":", label="noisy input")
    ax.axhline(pts[-1]["lowpass"], color="k", ls="--", label="low-pass + fit + GDP (baseline)")
    ax.set_xscale("log")
    ax.set_xticks(x, [f"{r['sequences']}\n({100 * r['fraction']:.0f}%)" for r in pts])
    ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax.set_xlabel("training sequences")
    ax.set_ylabel("test MPJPE (mm)")
    noise = {"noisy": "paper"}.get(pts[-1]["source"], pts[-1]["source"])
    ax.set_title(f"learning curve, {noise} noise, unseen objects")
    ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    out.with_suffix(".json").write_text(json.dumps({"points": pts}, indent=1) + "\n")
    print(json.dumps(pts, indent=1))


if __name__ == "__main__":
    main()
