"""``mtfactors render``: an animated GIF of one episode of the random policy."""

from __future__ import annotations

import json
import os
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import argparse


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    parser = subparsers.add_parser(
        "render",
        help="draw one episode of the random policy on the lake as an animated GIF",
        description="Run the uniform random policy for one episode of the lake crossing task from the paper's "
        "initial state (at most max_steps steps) and write every frame into an animated GIF.",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed of the episode and the policy (default 0)")
    parser.add_argument("--out", required=True, help="output file (.gif)")
    parser.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    parser.add_argument("--pixels", type=int, default=400, help="side of the picture in pixels (default 400)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> None:
    import numpy as np

    from .._validation import check_random_state
    from ..envs.gym_env import LakeCrossingEnv
    from ..envs.render import render_frame, save_gif

    start = time.perf_counter()
    if not str(args.out).lower().endswith(".gif"):
        raise ValueError(f"--out must end with .gif, got {args.out!r}")
    if not 0 < args.fps <= 100:
        raise ValueError(f"--fps must be in (0, 100], got {args.fps}")
    if not 32 <= args.pixels <= 4096:
        raise ValueError(f"--pixels must be in [32, 4096], got {args.pixels}")
    directory = os.path.dirname(os.path.abspath(args.out))
    if os.path.isdir(directory) and not os.access(directory, os.W_OK):
        raise OSError(f"cannot write {args.out}: directory {directory} is not writable")
    rng = check_random_state(args.seed, "--seed")
    env = LakeCrossingEnv()
    observation, _ = env.reset(seed=int(rng.integers(2**31)))
    frames = [render_frame(env.domain, observation, step=0, pixels=args.pixels, legend=True)]
    discounted, reward, terminated, truncated = 0.0, 0.0, False, False
    while not (terminated or truncated):
        action = int(rng.integers(env.action_space.n))
        observation, reward, terminated, truncated, _ = env.step(action)
        discounted += env.domain.gamma ** (env.steps - 1) * reward
        frames.append(render_frame(env.domain, observation, step=env.steps, pixels=args.pixels, legend=True))
    outcome = "goal" if terminated and reward > 0 else "shore" if terminated else "truncated"
    save_gif(frames, args.out, fps=args.fps)
    print(json.dumps({"out": args.out, "seed": args.seed, "steps": env.steps, "outcome": outcome,
                      "discounted_return": round(float(np.float64(discounted)), 6),
                      "seconds": round(time.perf_counter() - start, 3)}))
