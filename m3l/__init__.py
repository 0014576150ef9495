"""m3l: a reproduction harness for Masked Multimodal Learning (Sferrazza et al., ICLR 2024)."""

__version__ = "0.1.0"
