"""The `uvms bench ...` measurements: speed and accuracy figures against their goals, each
a module named after what it measures. Library code does not import them."""
