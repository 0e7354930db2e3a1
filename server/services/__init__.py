"""The service layer: the one place that reads and writes the database for the REST routes, the viser
view and the jobs. Every function takes a ``Session`` first and returns schemas of ``server.schemas``."""
