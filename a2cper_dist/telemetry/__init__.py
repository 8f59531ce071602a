"""Observability: the Prometheus endpoint, histograms, TensorBoard, the learner's heap."""
