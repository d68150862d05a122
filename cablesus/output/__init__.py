"""What a run writes: trajectory files, figures, the animation, the HTML viewer, the summary lines, the
read-outs along a run and its events."""
