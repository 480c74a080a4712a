"""Alignment of a suspect onto the original: pose (closed form when the vertex
correspondence is known), registration (ICP with scale, affine), and resampling on
the original's vertices (exact vertex matching, else normal-ray remeshing).

Argument order everywhere: the original first, then the suspect, keyword-only
(``V_suspect=``, ``F_suspect=``), so that two (m, 3) arrays cannot be swapped silently.
"""
