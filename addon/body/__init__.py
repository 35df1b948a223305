"""The articulated body model everyone stands on (pure numpy, no bpy)."""
