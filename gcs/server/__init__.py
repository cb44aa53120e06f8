"""The central server (`haucs server`): several farms' stations over the farm bus, one page."""
