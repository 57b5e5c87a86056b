"""Environments: Gymnasium envs and small MDPs with exact solutions.

``rlcourse.envs.make.make_env`` builds any of them by id (Atari with the DQN paper's
preprocessing). Nothing is imported here, so that loading one small MDP does not load
Gymnasium's registry.
"""
