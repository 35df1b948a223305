"""Action recognition in phase space (thesis chapter 4); pure numpy / scipy / scikit-learn, no bpy.

features (§4.3, §4.6.2) → embedding (Alg. 7, Alg. 8, §4.4.2, eq. 4.4, 4.12) → classifiers:
trajectory (Alg. 9, eq. 4.8–4.11), bodv (§4.4.5), forest (§4.5, eq. 4.13–4.16), baselines
(DTW-1NN); evaluation (protocols, accuracies, PNG figures), timeline (continuous recognition
into intervals), methods (the registry of classifiers by name), models (safe model files),
pipeline (files and labels → trained recognisers), datasets (segment cutting, mocap6,
procedural action sets).
"""
