"""Research tools of the project: the search that set the human controller's gait, and the walker's integration-step
study (``python -m kneecosim.tools.gait_search --help``, ``python -m kneecosim.tools.integration_study``)."""
