"""Command-line tools: replay, play, record, plot and demo."""
