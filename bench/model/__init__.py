"""The model: contracts a plugin implements, plant specs, LTI helpers, errors, the plugin registry and the controller families."""
