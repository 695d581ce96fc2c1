"""A Stop of observed quantities, fitted offline on the walks of training scenes and scored on
those of held-out ones (README, "A Stop fitted to what the agent observes").

Reads the JSON lines of `essg-eval --curves F --stop-signals` or `essg-learner --eval-only
--curves F --stop-signals` (`essg_sim::stopping::write_curves`): per episode its Node Recall
after every step and, per state, what an explorer replaying it reads there. A regressor
(ridge, and gradient-boosted trees) learns from the training files the Node Recall the next
K steps of the walk add, from the state's observed quantities only (the steps taken, the
explorer's best two-step score and its walk's gain per move, the worth its edges still hold,
the objects seen, their deficit to tau, the objects the last 1, 3 and 5 steps saw first).
The rule stops at the first state (from step --min-step on) whose prediction is below a
threshold, chosen on the training walks so that their mean length is --budget. Stopping
does not change the walk before it, so each rule is scored exactly on the recorded walks.

First the explorer's own Stop rule (`[stop] rule = "explorer"`: below, rate, rise, left, at)
over a grid, the five with the most training Node Recall within the budget, each scored on
the held-out walks. Then, per model and K: Node Recall and mean length on the training walks (in sample) and on
the held-out walks with the training threshold; beside them, on the held-out walks, the
threshold chosen on them (optimistic: it reads the held-out lengths) and the clock (every
episode ended as step --budget). Run through scripts/stop-fit.sh, which installs numpy and
scikit-learn in a virtual environment.
"""

import argparse
import json
import sys

import numpy as np
from sklearn.ensemble import HistGradientBoostingRegressor
from sklearn.linear_model import Ridge


def load(paths):
    eps = []
    for p in paths:
        with open(p) as f:
            for n, line in enumerate(f, 1):
                try:
                    e = json.loads(line)
                except json.JSONDecodeError as err:
                    sys.exit(f"{p}:{n}: not a JSON line ({err})")
                if "signals" not in e or "recall" not in e:
                    sys.exit(f"{p}:{n}: no signals (write the curves with --stop-signals)")
                if len(e["signals"]) != len(e["recall"]) - 1:
                    sys.exit(f"{p}:{n}: {len(e['signals'])} states for {len(e['recall']) - 1} steps")
                eps.append(e)
    if not eps:
        sys.exit(f"no episodes in {', '.join(paths)}")
    return eps


def features(e, budget):
    sig = e["signals"]
    seen = [s["seen"] for s in sig]
    rows = []
    for t, s in enumerate(sig):
        first = [seen[t] - (seen[t - k] if t >= k else 0) for k in (1, 3, 5)]
        rows.append([
            t / budget, (t / budget) ** 2,
            s["best"], np.log(s["best"] + 1e-4),
            s["walk"], np.log(s["walk"] + 1e-4),
            s["left"], np.log1p(s["left"]),
            s["seen"], np.log1p(s["seen"]), s["deficit"],
            *first, first[2] / (1 + s["seen"]),
        ])
    return np.array(rows)


def gains(e, k):
    r = e["recall"]
    last = len(r) - 1
    return np.array([r[min(t + k, last)] - r[t] for t in range(last)])


def ended(eps, stops):
    """Mean Node Recall and length of the walks ended by Stop at the first state t (Stop as
    step t + 1 keeps recall[t]) where `stops(e, t)` holds; else as each episode ended (by the
    policy's own Stop as step `last`, keeping recall[last - 1], or by the budget)."""
    recall, length = [], []
    for k, e in enumerate(eps):
        r = e["recall"]
        last = len(r) - 1
        t = next((t for t in range(last) if stops(k, e, t)), None)
        if t is not None:
            recall.append(r[t])
            length.append(t + 1)
        else:
            recall.append(r[last - 1] if e["stopped"] else r[last])
            length.append(last)
    return float(np.mean(recall)), float(np.mean(length))


def stop(eps, preds, c, min_step):
    """Stop at the first state from `min_step` on whose prediction is below `c`."""
    return ended(eps, lambda k, e, t: t >= min_step and preds[k][t] < c)


def threshold(eps, preds, budget, min_step):
    """The largest mean length within `budget`: bisection on the threshold (a higher one stops
    sooner)."""
    lo, hi = -2.0, 2.0
    for _ in range(60):
        mid = (lo + hi) / 2
        if stop(eps, preds, mid, min_step)[1] > budget:
            lo = mid
        else:
            hi = mid
    return hi


def rule(eps, below, rate, rise, left, at):
    """The explorer's StopRule (policy::StopRule, `[stop] rule = "explorer"`) on the recorded
    walks: Stop at the first state t where t + 1 >= at, or the best two-step score is below
    `below` while the walk's gain per move is below rate * (t / 25)^rise and the edges hold
    less than `left`."""
    def stops(k, e, t):
        s = e["signals"][t]
        due = at is not None and t + 1 >= at
        low = s["best"] < below and (rate is None or s["walk"] < rate * (max(t, 1) / 25) ** rise) and (left is None or s["left"] < left)
        return due or low

    return ended(eps, stops)


def rule_grid():
    for below in (0.005, 0.01, 0.02, 0.04):
        for rate in (None, 0.005, 0.01, 0.015, 0.02, 0.03):
            for rise in ((0.0,) if rate is None else (0.0, 2.0, 4.0, 6.0)):
                for left in (None, 50.0, 100.0, 200.0):
                    for at in (None, 30, 33):
                        yield below, rate, rise, left, at


def clock(eps, budget):
    b = int(budget)
    return float(np.mean([e["recall"][min(b, len(e["recall"]) - 1) - 1] if len(e["recall"]) - 1 >= b else e["recall"][-1] for e in eps]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", nargs="+", required=True, help="curves of the training scenes' walks")
    ap.add_argument("--test", nargs="+", required=True, help="curves of the held-out walks")
    ap.add_argument("--budget", type=float, default=25.0, help="mean episode length (steps)")
    ap.add_argument("--horizons", default="5,8", help="K: the steps ahead whose gain is predicted")
    ap.add_argument("--min-step", type=int, default=5, help="no Stop before this step")
    a = ap.parse_args()
    tr, te = load(a.train), load(a.test)
    xtr = [features(e, a.budget) for e in tr]
    xte = [features(e, a.budget) for e in te]
    print(f"episodes: {len(tr)} training, {len(te)} held out; the clock (Stop as step {a.budget:g}): "
          f"training {clock(tr, a.budget):.3f}, held out {clock(te, a.budget):.3f}")
    models = {
        "ridge": lambda: Ridge(alpha=1.0),
        "trees": lambda: HistGradientBoostingRegressor(max_iter=200, max_depth=4, learning_rate=0.05, random_state=0),
    }
    print(f"the explorer's Stop rules (below, rate, rise, left, at) with the most training Node Recall "
          f"within a mean of {a.budget:g} steps, on the held-out walks:")
    found = [(rule(tr, *p), p) for p in rule_grid()]
    found = sorted((x for x in found if x[0][1] <= a.budget + 1e-9), key=lambda x: -x[0][0])
    for (rtr, ntr), p in found[:5]:
        rte, nte = rule(te, *p)
        print(f"  {p}: training {rtr:.3f} after {ntr:.1f} | held out {rte:.3f} after {nte:.1f}")
    for k in (int(x) for x in a.horizons.split(",")):
        y = np.concatenate([gains(e, k) for e in tr])
        for name, make in models.items():
            m = make().fit(np.vstack(xtr), y)
            ptr = [m.predict(x) for x in xtr]
            pte = [m.predict(x) for x in xte]
            c = threshold(tr, ptr, a.budget, a.min_step)
            rtr, ntr = stop(tr, ptr, c, a.min_step)
            rte, nte = stop(te, pte, c, a.min_step)
            rbest, nbest = stop(te, pte, threshold(te, pte, a.budget, a.min_step), a.min_step)
            print(f"K {k:2d} {name:5s}: training {rtr:.3f} after {ntr:.1f} | held out {rte:.3f} after {nte:.1f} "
                  f"(threshold chosen on them: {rbest:.3f} after {nbest:.1f})")


if __name__ == "__main__":
    main()
