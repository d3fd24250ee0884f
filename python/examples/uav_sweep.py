"""100 UAV scenarios: the bundled UAV network (40 users, 4 UAVs) with 100 seeds of the
users' positions, each placed by annealing and solved at the file's β, on a local process
pool or on Ray; plots the distribution of the hard (arg-min routing) cost.

    python python/examples/uav_sweep.py                  # local pool, all CPUs
    python python/examples/uav_sweep.py --ray            # a local Ray cluster (ray.init)
    python python/examples/uav_sweep.py --scenarios 10 --out costs.svg

Writes a PNG with matplotlib if it is installed, else an SVG histogram drawn by hand.
"""

import argparse
import pathlib
import time

import numpy as np

import parasdm

ROOT = pathlib.Path(__file__).resolve().parents[2]


def histogram_svg(values, path, bins=15):
    counts, edges = np.histogram(values, bins=bins)
    width, height, pad = 640, 360, 50
    bar = (width - 2 * pad) / bins
    top = max(counts.max(), 1)
    rects = []
    for i, c in enumerate(counts):
        h = (height - 2 * pad) * c / top
        rects.append('<rect x="%.1f" y="%.1f" width="%.1f" height="%.1f" fill="#4878a8"/>'
                     % (pad + i * bar, height - pad - h, bar - 1, h))
    labels = ''.join('<text x="%.1f" y="%d" font-size="11" text-anchor="middle">%.3g</text>'
                     % (pad + i * bar, height - pad + 16, e) for i, e in enumerate(edges) if i % 3 == 0)
    svg = ('<svg xmlns="http://www.w3.org/2000/svg" width="%d" height="%d">'
           '<text x="%d" y="24" font-size="14" text-anchor="middle">hard cost of %d UAV scenarios</text>'
           '%s%s<text x="12" y="%d" font-size="11">count (max %d)</text></svg>'
           % (width, height, width // 2, len(values), ''.join(rects), labels, pad - 8, top))
    pathlib.Path(path).write_text(svg)


def plot(values, path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        path = pathlib.Path(path).with_suffix(".svg")
        histogram_svg(values, path)
        return path
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.hist(values, bins=15, color="#4878a8")
    ax.set_xlabel("hard cost")
    ax.set_ylabel("scenarios")
    ax.set_title("hard cost of %d UAV scenarios" % len(values))
    fig.tight_layout()
    fig.savefig(path)
    return path


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenarios", type=int, default=100)
    parser.add_argument("--ray", action="store_true", help="run on a local Ray cluster")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--out", default="uav-hard-costs.png")
    args = parser.parse_args()

    model = parasdm.load(ROOT / "models" / "uav-network.json")
    beta = model.to_dict()["solver"]["beta"]
    grid = [{"generate.seed": seed, "beta": beta} for seed in range(1, args.scenarios + 1)]
    executor = None
    if args.ray:
        import ray
        ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
        executor = ray
    start = time.perf_counter()
    results = parasdm.sweep(model, grid, executor=executor, workers=args.workers)
    seconds = time.perf_counter() - start
    costs = np.array([r.hard_cost for _, r in results], dtype=float)
    print("%d scenarios in %.1f s (%.2f per second); hard cost median %.4g, 5%%-95%% %.4g-%.4g"
          % (len(costs), seconds, len(costs) / seconds, np.median(costs),
             np.percentile(costs, 5), np.percentile(costs, 95)))
    print("wrote", plot(costs, args.out))


if __name__ == "__main__":
    main()
