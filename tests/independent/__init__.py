"""Implementations written from the contract alone, to cross-check the oracle."""
