"""One orchestrator per output layer: each reads its inputs, runs the step's array code and authors
its layer over the one before it.

* :mod:`.fit`: steps 1-6 (contour, silhouette, correspondences, arc length, ARAP, skeleton and
  thickness refit) into the fit layer over the template.
* :mod:`.material`: step 7 (atlas, bake, backdrop) into the material layer.
* :mod:`.animation`: step 8 (BVH retargeting) into the animation layer and its ``motion`` variants.
* :mod:`.motion`: one BVH motion as a stage of its own (``charanim bvh2usd``).
* :mod:`.run`: every step into one output folder, verified, written atomically.
"""
