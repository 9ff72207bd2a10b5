"""Work off the event loop: the job runner, worker entry points and tile decoding."""
