"""How the oracle runs in this process: devices, dealing rays, kept programs (rays.py)."""
