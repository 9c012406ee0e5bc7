"""The `imitation` library's MCE IRL (1.0.1) on a problem given as arrays: the peer of jaxal.core.mce in the bench.

Runs under a Python that has `imitation` (and torch); it imports nothing of jaxal. ``python imitation_peer.py IN.npz
OUT.json`` reads the tabular MDP (transition [S, A, S], one-hot observations), the demonstrations' discounted state
occupancy, the discount, the horizon and the iteration count, and writes the recovered state reward, its
occupancy measure from ``mce_occupancy_measures`` at a given reward, and the seconds.

Conventions of imitation 1.0.1 (read from its source, imitation/algorithms/mce_irl.py): ``horizon`` h counts h
actions and h + 1 states (D has h + 1 rows); the soft value iteration covers h states (Q[h-1] = R) so the last
action is uniform; and inside ``MCEIRL._train_step`` the soft value iteration is called without the discount
(``mce_occupancy_measures`` calls ``mce_partition_fh(env, reward=reward)``), so training discounts the
occupancy but not the values.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np


def main(inp: str, out: str) -> None:
    import torch as th
    from imitation.algorithms import mce_irl
    from imitation.rewards import reward_nets
    from imitation.util import logger as imit_logger
    from seals import base_envs

    data = np.load(inp)
    T, d0, om = data["transition"], data["d0"], data["demo_om"]
    gamma, h, iters, lr = float(data["gamma"]), int(data["horizon"]), int(data["n_iters"]), float(data["lr"])
    n_states = T.shape[0]
    env = base_envs.TabularModelPOMDP(transition_matrix=T, observation_matrix=np.eye(n_states, dtype=np.float32),
                                      reward_matrix=np.zeros(n_states), horizon=h, initial_state_dist=d0)
    # The forward pass at a given reward, with the discount passed to both halves (the aligned convention).
    t0 = time.perf_counter()
    _, _, pi = mce_irl.mce_partition_fh(env, reward=data["theta_check"], discount=gamma)
    D, _ = mce_irl.mce_occupancy_measures(env, pi=pi, discount=gamma)
    forward_s = time.perf_counter() - t0
    # A linear reward on one-hot observations: one weight per state (no bias, no hidden layer).
    net = reward_nets.BasicRewardNet(env.observation_space, env.action_space, use_action=False, hid_sizes=[])
    with th.no_grad():
        for p in net.parameters():
            p.zero_()
    trainer = mce_irl.MCEIRL(om, env, net, rng=np.random.default_rng(0), optimizer_cls=th.optim.SGD,
                             optimizer_kwargs={"lr": lr}, discount=gamma, linf_eps=0.0, grad_l2_eps=0.0,
                             log_interval=None, custom_logger=imit_logger.configure(format_strs=[]))
    t0 = time.perf_counter()
    trainer.train(max_iter=iters)
    train_s = time.perf_counter() - t0
    with th.no_grad():
        obs = th.as_tensor(env.observation_matrix, dtype=net.dtype)
        reward = mce_irl.squeeze_r(net(obs, None, None, None)).numpy()
    with open(out, "w") as f:
        json.dump({"reward": reward.tolist(), "D": D.tolist(), "forward_s": forward_s, "train_s": train_s,
                   "n_iters": iters}, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
