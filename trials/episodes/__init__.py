"""An episode: its spec, the one runner, the worlds it runs in, the executor and the capture."""
