"""The REST API: routers under ``/v1``, dependencies, and the error rendering."""
