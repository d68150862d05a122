"""Running the closed loop: the compiled Lie-group driver and its methods, the taut/slack hybrid run, a
scenario's simulation and the hover linearization."""
