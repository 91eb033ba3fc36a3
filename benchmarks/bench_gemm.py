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
