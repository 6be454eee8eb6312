"""Offline III: train a tracking policy on a reference in MuJoCo (rsl-rl PPO) and export it to ONNX.

config.py (what trains), gains.py (the drive the policy is trained and deployed with), motion.py (the
reference as the environment reads it), sim_pool.py (the parallel MuJoCo instances), tracking.py (rewards,
terminations, observations: pure maths), env.py (rsl-rl's VecEnv), train.py (`gvhc train`), export.py
(`gvhc export`), easy_reference.py (a short reference from a simulated run), mjlab_export.py (scale-out);
gpu_run.py (`make train-gpu`: mjlab training, evaluation, acceptance.py's verdict, policy_sidecar.py's shipping).
"""
