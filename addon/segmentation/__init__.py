"""Temporal clustering of motion into behaviours (thesis chapter 5); pure numpy, no bpy."""
