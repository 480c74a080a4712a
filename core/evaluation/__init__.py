"""Evaluation: the attacks of SPEC §4, the paper's visual metrics D and G, and MSDM2.

Pure numpy/scipy like the library, but not part of it: the Blender extension leaves
this sub-package out, and nothing in ``meshmark`` outside it imports it. The benchmark
engine, which also needs pymeshlab's attacks and distances, is ``meshlab_filters.bench``.
"""
