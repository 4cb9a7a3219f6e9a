"""MFM: multimodal factorized model (Tsai et al., ICLR 2019), the paper's baseline."""
