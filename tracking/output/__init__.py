"""What a run leaves for people: offscreen video rendering and plots."""
