"""eval: detector-in-the-loop evaluation, tables, plots and video (issues to come; nothing here yet)."""
