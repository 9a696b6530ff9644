"""The oracle: what it computes, in pure JAX. Importing it changes nothing in the process; how it
runs (devices, kept programs, XLA's flags) is `gi_oracle.runtime`, switched on by its `configure()`."""
