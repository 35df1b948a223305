"""Markerless tracking by analysis by synthesis (thesis chapter 3); pure numpy, no bpy."""
