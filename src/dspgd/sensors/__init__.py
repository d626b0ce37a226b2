"""Wavefront sensors and the detector (each a module; nothing is imported here).

=======================  ================================================================
module                   what
=======================  ================================================================
``shack_hartmann``       diffractive and geometric Shack-Hartmann: spots, slopes, S_r, J2
``point_diffraction``    the point-diffraction interferometer: per-region intensities
``regions``              pixel-to-region averaging over actuator blocks
``centroids``            centre of gravity and spot sharpness of lenslet images
``detector``             photon and read noise, bit depth, full scale
=======================  ================================================================
"""
