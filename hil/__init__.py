"""Hardware-in-the-loop harness: runs scenarios, scores them, writes reports."""
