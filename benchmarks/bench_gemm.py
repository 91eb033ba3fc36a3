"""The GEMM bound of a TD3 update: the matrix products of one update, timed alone.

The products are those :mod:`uavflow.agents.td3` runs, with the same shapes, operand
layouts and ops (``baddbmm`` forward, ``bmm`` backward), on preallocated operands with
``out=``, so nothing but the GEMMs is timed: per update the target actor and critics, the
critics forward and backward, and every ``policy_delay``-th update the actor forward, Q1
forward, Q1 backward to the action and the actor backward. An update cannot be faster than
this, so env steps/s <= 1 / (updates_per_step * bound); ``benchmarks/bench_train.py`` reports
the ratio to it in the same run.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_gemm.py [--preset paper] [--rounds 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from uavflow.agents import TD3Config


def _products(config: TD3Config, obs_dim: int, act_dim: int) -> tuple[list, list]:
    """(critic-step products, actor-step products) as ``(fn, args)`` with fresh operands."""
    b, hidden = config.batch_size, list(config.hidden)
    actor = [obs_dim, *hidden, act_dim]
    critic = [obs_dim + act_dim, *hidden, 1]

    def fwd(sizes: list[int], c: int) -> list:
        out = []
        for i in range(len(sizes) - 1):
            w = torch.randn(c, sizes[i + 1], sizes[i])
            bias, x = torch.randn(c, 1, sizes[i + 1]), torch.randn(c, b, sizes[i])
            out.append((torch.baddbmm, (bias, x, w.transpose(1, 2)),
                        torch.empty(c, b, sizes[i + 1])))
        return out

    def bwd(sizes: list[int], c: int, weights: bool, input_cols: int | None) -> list:
        out = []
        for i in range(len(sizes) - 2, -1, -1):
            g = torch.randn(c, b, sizes[i + 1])
            w = torch.randn(c, sizes[i + 1], sizes[i])
            if weights:
                out.append((torch.bmm, (g.transpose(1, 2), torch.randn(c, b, sizes[i])),
                            torch.empty(c, sizes[i + 1], sizes[i])))
            if i > 0:
                out.append((torch.bmm, (g, w), torch.empty(c, b, sizes[i])))
            elif input_cols is not None:
                out.append((torch.bmm, (g, w[:, :, -input_cols:]), torch.empty(c, b, input_cols)))
        return out

    critic_step = fwd(actor, 1) + fwd(critic, 2) + fwd(critic, 2) + bwd(critic, 2, True, None)
    actor_step = fwd(actor, 1) + fwd(critic, 1) + bwd(critic, 1, False, act_dim) + bwd(
        actor, 1, True, None)
    return critic_step, actor_step


def flops(products: list) -> float:
    total = 0.0
    for _fn, args, out in products:
        k = args[-2].shape[-1]
        total += 2.0 * out.numel() * k
    return total


def _time(products: list, reps: int) -> float:
    for fn, args, out in products:  # warm-up
        fn(*args, out=out)
    t0 = time.perf_counter()
    for _ in range(reps):
        for fn, args, out in products:
            fn(*args, out=out)
    return (time.perf_counter() - t0) / reps


def gemm_bound(config: TD3Config, obs_dim: int, act_dim: int, rounds: int = 50,
               reps: int = 20) -> dict[str, float]:
    """Seconds per update spent in GEMMs alone (median over ``rounds`` of ``reps``), its
    products and FLOPs per update, and the steps/s bound at the config's updates_per_step."""
    critic_step, actor_step = _products(config, obs_dim, act_dim)
    times = [_time(critic_step, reps) + _time(actor_step, reps) / config.policy_delay
             for _ in range(rounds)]
    t = float(np.median(times))
    n = len(critic_step) + len(actor_step) / config.policy_delay
    fl = flops(critic_step) + flops(actor_step) / config.policy_delay
    return {"seconds_per_update": t, "products_per_update": n, "mflop_per_update": fl / 1e6,
            "gflops": fl / t / 1e9, "bound_steps_per_s": 1.0 / (t * config.updates_per_step)}


def flat_vs_foreach(config: TD3Config, obs_dim: int, act_dim: int, rounds: int = 50,
                    reps: int = 20) -> dict[str, float]:
    """Microseconds per critic Adam step and per target update (actor + critics): one fused op
    on a flat buffer (what the agent does) vs. the same ops over per-layer tensors
    (``torch._fused_adam_`` / ``torch._foreach_lerp_`` on lists) vs. ``torch.optim.Adam``
    (fused) on per-layer parameters (before issue 14). Interleaved, median of ``rounds``."""
    from uavflow.agents.td3 import layer_shapes

    hidden = list(config.hidden)
    critic = [s for s in layer_shapes([obs_dim + act_dim, *hidden, 1], 1) for _ in range(2)]
    actor = layer_shapes([obs_dim, *hidden, act_dim], 1)
    per = [torch.randn(s) for s in critic]
    flat = torch.cat([p.reshape(-1) for p in per])
    state = [[torch.randn(p.shape) for p in per] for _ in range(3)]  # grad, exp_avg, exp_avg_sq
    flat_state = [torch.cat([t.reshape(-1) for t in ts]) for ts in state]
    steps, flat_step = [torch.zeros(()) for _ in per], [torch.zeros(())]
    params = [torch.nn.Parameter(p.clone()) for p in per]
    for p, g in zip(params, state[0], strict=True):
        p.grad = g
    opt = torch.optim.Adam(params, lr=config.lr_critic, fused=True)
    kw = dict(lr=config.lr_critic, beta1=0.9, beta2=0.999, weight_decay=0.0, eps=1e-8,
              amsgrad=False, maximize=False)
    everything = per + [torch.randn(s) for s in actor]
    targets = [t.clone() for t in everything]
    flat_all, flat_target = torch.cat([t.reshape(-1) for t in everything]), torch.randn(
        sum(t.numel() for t in everything))
    cases = {
        "adam: one fused op, flat": lambda: torch._fused_adam_(
            [flat], [flat_state[0]], [flat_state[1]], [flat_state[2]], [], flat_step, **kw),
        "adam: one fused op, per-layer lists": lambda: torch._fused_adam_(
            per, *state, [], steps, **kw),
        "adam: torch.optim.Adam(fused=True), per-layer": opt.step,
        "target: lerp_, flat": lambda: flat_target.lerp_(flat_all, config.tau),
        "target: _foreach_lerp_, per-layer": lambda: torch._foreach_lerp_(
            targets, everything, config.tau),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(rounds):
        for name, fn in cases.items():
            fn()
            t0 = time.perf_counter()
            for _ in range(reps):
                fn()
            times[name].append((time.perf_counter() - t0) / reps * 1e6)
    return {k: float(np.median(v)) for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper", choices=("paper", "default"))
    parser.add_argument("--rounds", type=int, default=50)
    parser.add_argument("--obs-dim", type=int, default=17, help="the urban env's default: 17")
    args = parser.parse_args()
    torch.set_num_threads(1)
    r = gemm_bound(TD3Config.preset(args.preset), args.obs_dim, 2, args.rounds)
    print(f"TD3 `{args.preset}`: {r['products_per_update']:.1f} GEMMs, "
          f"{r['mflop_per_update']:.0f} MFLOP per update in {r['seconds_per_update'] * 1e3:.2f} ms "
          f"({r['gflops']:.0f} GFLOP/s): at most {r['bound_steps_per_s']:.0f} env steps/s")
    for name, us in flat_vs_foreach(TD3Config.preset(args.preset), args.obs_dim, 2).items():
        print(f"{name}: {us:.1f} us")


if __name__ == "__main__":
    main()


class GemmBoundIterations:
    """Stands in for a TD3 agent in ``bench_train``'s round-robin: an "iteration" of
    ``steps_per_iteration`` env steps runs the GEMMs of its updates alone, so its steps/s is
    the GEMM bound measured in the same rounds as the agents."""

    def __init__(self, config: TD3Config, obs_dim: int, act_dim: int,
                 steps_per_iteration: int = 1000) -> None:
        self.critic_step, self.actor_step = _products(config, obs_dim, act_dim)
        self.config, self.steps_per_iteration = config, steps_per_iteration
        self.env_steps = 0
        self.env = type("NoEnv", (), {"num_envs": config.num_envs})()

    def train_iteration(self) -> None:
        updates = round(self.steps_per_iteration * self.config.updates_per_step)
        for k in range(updates):
            for fn, args, out in self.critic_step:
                fn(*args, out=out)
            if (k + 1) % self.config.policy_delay == 0:
                for fn, args, out in self.actor_step:
                    fn(*args, out=out)
        self.env_steps += self.steps_per_iteration
