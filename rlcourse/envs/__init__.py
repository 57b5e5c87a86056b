"""Environments: Gymnasium envs and small MDPs with exact solutions."""
