"""What a user runs on finished results: `hopper animate` (orchestrator.app.animate) and
`hopper plot` (orchestrator.app.plot_cmd), reading a results folder (orchestrator.app.results)."""
