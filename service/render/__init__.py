"""Pictures: the plan preview, its elevation profile and the tile hillshade."""
