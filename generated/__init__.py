"""Generated model artifacts of cablesus -- generated, do not edit (make regenerate)."""
