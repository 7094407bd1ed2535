"""Test-wide settings."""



import torch  # noqa: E402

# Small tensors, 2 shared cores: one intra-op thread avoids the oversubscription that made the suite
# several times slower (see woi.utils.threads).
torch.set_num_threads(1)
