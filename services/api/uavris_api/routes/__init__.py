"""One module per resource: health, scenarios, runs, episodes, events."""
