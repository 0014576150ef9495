"""Networks of M3L: the multimodal encoder, the masked autoencoder around it, the PPO policy."""

from m3l.models.encoder import MultimodalEncoder, Transformer, sincos_2d
from m3l.models.mae import MAE
from m3l.models.network import NetworkConfig
from m3l.models.policy import M3LPolicy

__all__ = ["MAE", "M3LPolicy", "MultimodalEncoder", "NetworkConfig", "Transformer", "sincos_2d"]
