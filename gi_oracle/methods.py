"""The oracle's rendering methods, by the names the library and the command line give them
(docs/methods.md). No imports: the command line's parsers read it before JAX may start."""

METHODS = ("whitted", "distribution", "path", "radiosity")
