"""The shared driving feature layer: windowed loading of dataset features and policy frames."""
