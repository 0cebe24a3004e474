"""cellctl controller: device layer, cell state machine and command line."""
