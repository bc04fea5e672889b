"""Results: result types and metrics, CSV/JSON writers, figures and visualisation."""
