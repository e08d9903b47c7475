"""The garden model: plant types, garden states, metrics, the growth simulator and the policies."""
