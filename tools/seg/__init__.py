"""Segmentation training on plain torch: UNet with a ResNet encoder, data from the twin camera."""
