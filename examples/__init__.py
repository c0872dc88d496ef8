"""Third-party trainers on our world (run as `python -m examples.NAME`); nothing imports these."""
