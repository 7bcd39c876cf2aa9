"""rdpe_envs: Gymnasium and TorchRL environments built on rdpe_torch."""
