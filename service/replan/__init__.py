"""Standing missions: their store, the re-plan policy and the loop that runs it."""
