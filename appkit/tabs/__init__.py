"""One module per tab of the app: its handlers, what they check and what they stream."""
