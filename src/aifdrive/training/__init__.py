"""Training of the PPO-LSTM baseline (torch, sb3-contrib: the ``rl`` extra); the trained actor runs in
``aifdrive.agents.ppo_lstm``.

* ``reward``: the training reward as named terms (NumPy or JAX; no torch).
* ``envs``: the Gymnasium wrappers and the batched JAX training env, both on that reward.
* ``train``: RecurrentPPO training into a checkpoint folder, with its learning curve and config.json.
* ``export``: the actor's arrays -> ``policy.npz``, and the torch-vs-JAX action check.
* ``checkpoint_eval``: a checkpoint's ``eval.json`` from the evaluation harness (no torch).
"""
