"""The boat process: links in, guidance, heading control, modes, rudder out."""
