"""The ``ridgevalley`` command line: plan, mission, upload, features, serve, replan."""
