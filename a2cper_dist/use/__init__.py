"""Using a trained agent: the Python API, loading an agent, evaluation episodes, video, attention maps, export."""
