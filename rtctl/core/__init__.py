"""The bottom layer: types and interfaces every other package may use."""
