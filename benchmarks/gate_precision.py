"""How the matmul dtype and the shared-latent Q change the gates' decisions: one tiny gem agent
trained on the CPU, then both gates (eq:bc_gating, eq:reg_gating) on the same replayed batches
with the same keys under float32 and bf16 matmuls, each with and without the shared-latent Q.
Prints each setting's pass rate over the real plans and the fraction of decisions that differ
from float32 without sharing.

    PYTHONPATH=$PWD python benchmarks/gate_precision.py [STEPS] [key=value ...]

STEPS (default 6000) agent steps of `preset=cpu` on cartpole-swingup (4 envs, about 4 minutes
on a 2-core CPU); the gates then see 8 batches of 256 sub-trajectories. The latents are the
encoded observations (the update uses its rollout latents: the same comparison).
"""

import dataclasses
import sys
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from gem_mjx import agent as agent_lib
from gem_mjx import config, gating, losses
from gem_mjx import replay as replay_lib
from gem_mjx.host import loop


def main(args):
    steps = int(args[0]) if args and "=" not in args[0] else 6000
    overrides = [a for a in args if "=" in a]
    with tempfile.TemporaryDirectory() as tmp:
        cfg = config.load(["algo=gem", "preset=cpu", "task=cartpole-swingup", "seeds=1", f"steps={steps}",
                           "seed_steps=1000", "log_every=1000", "eval_every=1000000", "progress=false",
                           "checkpoint_every=0", "save_replay=false", "shared_latent_q=false", "matmul_dtype=float32",
                           f"run_dir={tmp}/run", *overrides])
        result = loop.train(cfg, echo=lambda *_: None)
    seed = jax.tree.map(lambda x: x[0], result.carry.seeds)
    model = result.trainer.model
    params = losses.detach_qs(seed.agent.params)
    gates = agent_lib.gates_of(cfg, model)
    decisions = {}
    for trial in range(8):
        key = jax.random.PRNGKey(100 + trial)
        batch = replay_lib.sample(seed.replay, key, 256, cfg.planner.horizon)
        z = jnp.stack([model.encode(params, batch.obs[t]) for t in range(cfg.planner.horizon)])
        means, log_stds = model.pi(params, z)
        real = np.asarray(batch.planned)
        for role, spec in gates.items():
            i = model.policy_roles.index(role)
            for dtype in ("float32", "bfloat16"):
                typed = dataclasses.replace(model, cfg=dataclasses.replace(model.cfg, matmul_dtype=dtype))
                for share in (False, True):
                    passed = gating.passes(typed, params, z, batch.plan_mean, means[i], log_stds[i],
                                           agent_lib.GATE_Q_ROLE[role], dataclasses.replace(spec, share_latent=share),
                                           jax.random.fold_in(key, 7))
                    decisions.setdefault((role, dtype, share), []).append(np.asarray(passed)[real])
    print(f"gem, {cfg.env.task}, preset=cpu, {steps} steps; gate temperatures "
          + ", ".join(f"{role} {spec.lam:g}" for role, spec in gates.items()))
    print("| gate | matmuls | shared-latent Q | targets | pass rate | decisions unlike float32, not shared |")
    print("|---|---|---|---|---|---|")
    for role in gates:
        base = np.concatenate(decisions[(role, "float32", False)])
        for dtype in ("float32", "bfloat16"):
            for share in (False, True):
                got = np.concatenate(decisions[(role, dtype, share)])
                print(f"| {role} | {dtype} | {share} | {got.size} | {got.mean():.4f} | {np.mean(got != base):.4f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
