"""Action recognition in phase space (thesis chapter 4); pure numpy, no bpy."""
