"""Prune-point training: a leaf-centre heatmap UNet with a domain-adversarial branch."""
