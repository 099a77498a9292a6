"""``python -m tuning harden FILE``: a plan-tracking law tuned for robustness through the closed
loop, by gradient and by an evolution strategy, on the same budget of training rollouts.

A law from ``python -m tuning track`` replays a plan made for the nominal robot. Here its
feed-forward torques and feedback gains are tuned over perturbed robots. The coordinates are an
offset (N m) added to every torque knot, shape ``(S, K, motors)``, and the log of a scale on each
stride's gains, shape ``(S,)``. Both start at zero, which is the file's own law. The rollout
still clips the total torque to the motor limit.

The objective is the sweep's robust ``J``: the mean over ``samples`` training draws of ``J +
(K + 1) success``. The draws are the Monte-Carlo protocol's (``--robust``, seed ``--seed``), the
same batch at every evaluation. Both methods get ``budget`` training rollouts:

* ``gradient``: Adam on ``-J`` by reverse mode through the closed loop (every draw's whole
  climb, grasps included; ``SimConfig(checkpoint=True)``), one step per ``samples`` rollouts;
* ``es``: the robust polish's elitist ``(mu + lambda)`` strategy: each generation,
  ``population`` candidates, each a random elite member plus ``sigma N(0, I)`` (N m on the
  torque offsets, :data:`GAIN_SIGMA` times that on the log gains; ``sigma`` decays
  geometrically; the first generation holds the start itself), and the ``keep`` best stay.

Each method's result at any moment is the best candidate by training ``J`` so far. ``points``
times per method it is held out on ``curve`` draws of seed ``holdout_seed``, which no method
trains on, and written as ``OUT/METHOD.json`` (an interrupted run keeps the best law so far). At the end each method's result is written as a parameter file and held out through
the Monte-Carlo runner on ``holdout`` draws of that seed, as is the file it started from. The
held-out figures are never used to select anything.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

import jaxbrach as jb
from jaxbrach.core.errors import check_integer, check_positive

from ._objective import climb_score, robust_value
from ._progress import Progress
from ._sweep import DEFAULT_ROBUST, HOLDOUT_OFFSET, held_out

METHODS = ("gradient", "es")
LABELS = {"gradient": "Adam, reverse mode through the closed loop", "es": "elitist evolution strategy"}
GAIN_SIGMA = 0.2  # ES step on a log gain scale per N m of torque step


@dataclasses.dataclass(frozen=True)
class Hardening:
    """Sizes: ``budget`` training rollouts per method over ``samples`` draws; the ES's
    ``population``, ``keep`` and ``sigma0 -> sigma1`` (N m); Adam's ``lr`` (N m and log gain per
    step); the curve's ``points`` on ``curve`` draws; the results' ``holdout`` draws."""

    budget: int = 2048
    samples: int = 32
    population: int = 8
    keep: int = 4
    sigma0: float = 0.3
    sigma1: float = 0.05
    lr: float = 0.02
    points: int = 8
    curve: int = 200
    holdout: int = 1000
    seed: int = 0
    holdout_seed: int = HOLDOUT_OFFSET  # the sweep's held-out seed for its seed 0
    robust: str = DEFAULT_ROBUST

    def validate(self) -> Hardening:
        for name, low in (("samples", 1), ("population", 1), ("keep", 1), ("points", 1), ("curve", 1), ("holdout", 1)):
            check_integer(name, getattr(self, name), low, 1 << 24)
        for name in ("seed", "holdout_seed"):
            check_integer(name, getattr(self, name), 0, 1 << 32)
        if self.seed == self.holdout_seed:
            raise jb.InputError(f"holdout_seed={self.holdout_seed} must differ from seed: it draws the held-out robots")
        check_integer("budget", self.budget, self.samples * self.population, 1 << 31)  # one ES generation
        for name in ("sigma0", "sigma1", "lr"):
            check_positive(name, getattr(self, name))
        if self.sigma1 > self.sigma0:
            raise jb.InputError(f"sigma1={self.sigma1:g} must be <= sigma0={self.sigma0:g}")
        jb.parse_axes(self.robust)  # an unknown axis or size is refused here, before anything compiles
        return self


def plan_scenario(path: str) -> jb.Scenario:
    """The parameter file at ``path``; refused unless its elbow law is a plan-tracking law."""
    sc = jb.load_params(path)
    if getattr(sc.controller, "kind", None) != "plan":
        raise jb.InputError(
            f"{path}: controller {getattr(sc.controller, 'kind', sc.controller)!r} is not a plan-tracking law "
            "(harden tunes the laws that `python -m tuning track` writes)"
        )
    return sc


def _tuned_law(law, theta, xp=jnp):
    """``law`` with ``theta``'s torque offsets (N m) and per-stride log gain scales (in ``xp``:
    jax.numpy inside the tuner, numpy for the file, at the file's precision)."""
    scale = xp.exp(theta["gain"])[:, None, None, None]
    return dataclasses.replace(law, torque=xp.asarray(law.torque) + theta["torque"], gain=xp.asarray(law.gain) * scale)


def closed_loop(sc: jb.Scenario, train: jb.Draw, dtype=jnp.float32):
    """``(summaries, objective, zero)`` for the plan law of ``sc`` in ``dtype``:
    ``summaries(theta, draws, config)`` the rollouts of the law tuned by ``theta`` on ``draws``,
    ``objective(theta, config)`` its robust ``J`` and success rate on the training draws
    ``train``, ``zero`` the coordinates of the file's own law."""
    strides = int(sc.config.target_strides)
    params = jb.cast(sc.params(), dtype)
    law = params.controller
    train = jb.cast(train, dtype)

    def summaries(theta, draws, config):
        tuned = dataclasses.replace(params, controller=_tuned_law(law, theta))
        return jax.vmap(lambda d: jb.rollout(config, jb.apply_draw(tuned, d), d.q0))(draws)

    def objective(theta, config):
        s = summaries(theta, train, config)
        values = jax.vmap(lambda one, d: climb_score(one, d.world.slope, strides))(s, train)
        return robust_value(values, s.success, strides), jnp.mean(s.success)

    zero = {"torque": jnp.zeros_like(law.torque), "gain": jnp.zeros(law.duration.shape, dtype)}
    return summaries, objective, zero


def harden(path: str, settings: Hardening = Hardening(), *, out: str, methods=METHODS, progress: bool = True) -> dict:
    """Tune the plan law of the parameter file ``path`` by each of ``methods``; write
    ``OUT/METHOD.json`` (each result), ``harden.json`` and ``harden.png``; return the report."""
    settings = settings.validate()
    sc = plan_scenario(path)
    for method in methods:
        if method not in METHODS:
            raise jb.InputError(f"method {method!r} is not one of: {', '.join(METHODS)}")
    axes = jb.parse_axes(settings.robust)
    train = jb.draw_batch(sc, axes, settings.samples, settings.seed)
    curve_draws = jb.cast(jb.draw_batch(sc, axes, settings.curve, settings.holdout_seed), jnp.float32)
    summaries, objective, zero = closed_loop(sc, train)
    flat0, unravel = ravel_pytree(zero)
    config = jb.draw_config(sc.config, axes)  # a delay axis needs its buffer
    reverse = dataclasses.replace(config, checkpoint=True)
    value_and_grad = jax.jit(jax.value_and_grad(lambda th: objective(th, reverse), has_aux=True))
    population_j = jax.jit(jax.vmap(lambda flat: objective(unravel(flat), config)))
    successes = jax.jit(lambda flat: jnp.mean(summaries(unravel(flat), curve_draws, config).success))
    say = (lambda text: print(text, file=sys.stderr, flush=True)) if progress else (lambda text: None)
    os.makedirs(out, exist_ok=True)
    provenance = jb.provenance_now("python -m tuning harden", params=path, **dataclasses.asdict(settings))
    start = float(successes(flat0))
    report = {
        "params": path,
        "slope": float(sc.world.slope),
        "strides": int(sc.config.target_strides),
        "settings": dataclasses.asdict(settings),
        "start": {"curve": start, "heldout": _held_out(path, axes, settings)},
        "methods": {},
        "provenance": provenance,
    }
    say(f"harden: {path} held out {_rate(report['start']['heldout'])}")

    def write(method, flat, used):
        """The law at ``flat`` as ``OUT/METHOD.json``, after ``used`` training rollouts."""
        file = os.path.join(out, f"{method}.json")
        theta = jax.tree.map(np.asarray, unravel(jnp.asarray(flat)))
        law = _tuned_law(sc.controller, theta, np)
        summary = f"{sc.summary}, tuned over perturbed robots ({LABELS[method]})"
        prov = dict(provenance, method=method, rollouts=used)
        jb.save_params(
            file, sc.replace(name=f"plan-tracking-{method}", summary=summary, controller=law, provenance=prov)
        )
        return file

    for method in methods:
        total = _rollouts(settings, method)
        marks = [round(total * (i + 1) / settings.points) for i in range(settings.points)]
        bar = Progress(total, f"harden {method}", progress)
        curve = [dict(rollouts=0, seconds=0.0, heldout=start)]
        clock = [0.0]  # tuning seconds, the held-out evaluations left out

        def record(used, best, method=method, curve=curve, marks=marks, clock=clock, bar=bar):
            """After ``used`` rollouts with ``best`` = (J, flat, success): where a mark is passed, a
            curve point and the best law so far written (an interrupted run keeps it)."""
            if marks and used >= marks[0]:
                while marks and marks[0] <= used:  # one point for every mark passed
                    marks.pop(0)
                point = dict(rollouts=used, seconds=round(clock[0], 2), train_j=best[0], train_success=best[2])
                curve.append(point | {"heldout": float(successes(jnp.asarray(best[1])))})
                write(method, best[1], used)
            bar.update(used, f"J {best[0]:.3f}, held out {100 * curve[-1]['heldout']:.1f} %")

        if method == "gradient":
            best = _gradient(settings, flat0, unravel, value_and_grad, record, clock)
        else:
            best = _evolution(settings, flat0, population_j, record, clock, n_torque=zero["torque"].size)
        seconds = bar.close(f"J {best[0]:.3f}")
        file = write(method, best[1], total)
        held = _held_out(file, axes, settings)
        report["methods"][method] = {
            "params_file": file,
            "train_j": best[0],
            "train_success": best[2],
            "rollouts": total,
            "tuning_seconds": round(clock[0], 2),
            "wall_seconds": round(seconds, 2),
            "heldout": held,
            "curve": curve,
        }
        say(f"harden {method}: {file} held out {_rate(held)}")
        jb.write_text(os.path.join(out, "harden.json"), json.dumps(report, indent=1) + "\n")
    from ._harden_report import figure  # noqa: PLC0415 (matplotlib only when a figure is drawn)

    report["figure"] = figure(report, os.path.join(out, "harden.png"))
    jb.write_text(os.path.join(out, "harden.json"), json.dumps(report, indent=1) + "\n")
    return report


def _held_out(path: str, axes, settings: Hardening) -> dict:
    """The parameter file at ``path`` on ``holdout`` Monte-Carlo draws of ``holdout_seed``."""
    wins, n, low, high = held_out(path, axes, settings.holdout, settings.holdout_seed)
    return {"n": n, "successes": wins, "rate": wins / n, "low": low, "high": high}


def _rate(held: dict) -> str:
    return f"{held['successes']}/{held['n']} ({100 * held['rate']:.1f} %)"


def _rollouts(settings: Hardening, method: str) -> int:
    """The training rollouts ``method`` spends within the budget: whole Adam steps of ``samples``
    draws, or whole ES generations of ``population`` candidates (the first holds the start)."""
    per = settings.samples if method == "gradient" else settings.samples * settings.population
    return settings.budget // per * per


def _gradient(settings, flat0, unravel, value_and_grad, record, clock):
    """Adam on ``-J``: ``(J, flat, train success)`` of the best iterate by training ``J``."""
    opt = optax.adam(settings.lr)
    theta = unravel(flat0)
    state = opt.init(theta)
    best = (-math.inf, flat0, 0.0)
    for step in range(settings.budget // settings.samples):
        tick = time.perf_counter()
        (value, success), grad = value_and_grad(theta)
        value, success = float(value), float(success)
        if value > best[0]:
            best = (value, ravel_pytree(theta)[0], success)
        updates, state = opt.update(jax.tree.map(jnp.negative, grad), state, theta)
        theta = optax.apply_updates(theta, updates)
        clock[0] += time.perf_counter() - tick
        record((step + 1) * settings.samples, best)
    return best


def _evolution(settings, flat0, population_j, record, clock, n_torque: int):
    """The elitist ES: ``(J, flat, train success)`` of the best candidate by training ``J``
    (``flat``'s first ``n_torque`` entries are torque offsets, the rest log gains; the first
    generation holds the start and ``population - 1`` children of it)."""
    scale = np.concatenate([np.ones(n_torque), np.full(flat0.shape[0] - n_torque, GAIN_SIGMA)])
    flat0 = np.asarray(flat0)
    elite = [(-math.inf, flat0, 0.0)]
    generations = _rollouts(settings, "es") // (settings.population * settings.samples)
    for g in range(generations):
        tick = time.perf_counter()
        sigma = settings.sigma0 * (settings.sigma1 / settings.sigma0) ** (g / max(generations - 1, 1))
        rng = np.random.default_rng((settings.seed, g))
        parents = rng.integers(len(elite), size=settings.population)
        step = sigma * scale * rng.standard_normal((settings.population, flat0.shape[0]))
        if g == 0:
            step[0] = 0.0  # the start itself
        children = (np.stack([elite[i][1] for i in parents]) + step).astype(flat0.dtype)
        js, ss = population_j(jnp.asarray(children))
        pool = [e for e in elite if np.isfinite(e[0])] + list(zip(map(float, js), children, map(float, ss)))
        elite = sorted(pool, key=lambda e: -e[0])[: settings.keep]
        clock[0] += time.perf_counter() - tick
        record((g + 1) * settings.population * settings.samples, elite[0])
    return elite[0]
