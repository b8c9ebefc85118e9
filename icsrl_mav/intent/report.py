"""Plot an ``evaluate-intent`` result: PA and ADE against the horizon for each predictor.

python -m icsrl_mav.intent.report RESULT.json docs/img/intent_horizons.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

LABELS = {"lstm": "LSTM (ours)", "kf_cv": "Kalman CV extrapolation", "last_position": "last position"}


def plot_horizons(result: dict, png: Path) -> None:
    """Two panels (PA at the result's radius, ADE in metres) over the leads in ``by_horizon_s``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = result["by_horizon_s"]
    horizons = sorted(table, key=float)
    xs = [float(h) for h in horizons]
    fig, (ax_pa, ax_ade) = plt.subplots(1, 2, figsize=(10, 4))
    for name, label in LABELS.items():
        ax_pa.plot(xs, [100 * table[h][name]["pa"] for h in horizons], marker="o", label=label)
        ax_ade.plot(xs, [table[h][name]["ade_m"] for h in horizons], marker="o", label=label)
    ax_pa.set(xlabel="horizon H (s)", ylabel=f"PA at r = {result['radius_m']:g} m (%)", ylim=(0, 101))
    ax_ade.set(xlabel="horizon H (s)", ylabel="ADE over leads 1..H (m)", yscale="log")
    for ax in (ax_pa, ax_ade):
        ax.grid(alpha=0.3)
    ax_pa.legend(loc="lower left")
    fig.suptitle(
        f"Intent prediction on held-out episodes (seed {result.get('seed')}, {result.get('episodes')} episodes, "
        f"{result['samples']} samples)"
    )
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("result", type=Path, help="JSON written by icsrl evaluate-intent --json")
    parser.add_argument("png", type=Path, help="output image")
    args = parser.parse_args(argv)
    plot_horizons(json.loads(args.result.read_text()), args.png)
    print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
