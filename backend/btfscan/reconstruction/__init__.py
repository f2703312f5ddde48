"""Reconstruction of a hemisphere scan's every pair from its measured ones (`base`: the contract)."""
