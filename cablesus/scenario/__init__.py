"""Scenario files: the document and its validation, the [simulation] and controller tables, the value
readers (one line per mistake) and the paper's initial state."""
