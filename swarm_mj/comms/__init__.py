"""The communication layer: the PISA set autoencoder and neighbourhood sets (pure torch)."""

from swarm_mj.comms.neighbourhood import build_sets
from swarm_mj.comms.pisa import SetAutoencoder

__all__ = ["SetAutoencoder", "build_sets"]
