"""Robot, object catalog, task scenes, physics engines, EE control, observations, experts, headless GL, rendering."""
