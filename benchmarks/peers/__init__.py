"""The benchmark workloads written for each implementation (dspgd, numpy, HCIPy, OOPAO).

Every module exposes ``AVAILABLE`` (the peer imports), and where it can express them
``spgd(screens, n, gamma, tau, seed)`` (an object with ``step()`` and ``strehl()``) and
``shack_hartmann(screen)`` (a callable doing one reading). Phases are radians at the
simulation wavelength; a unit command raises the mirror phase by 1 rad at its actuator
(Gaussian influence, coupling 0.15 at the neighbouring actuator, pitch D/N, actuators at the
centres of an N x N split of the pupil), and the Strehl ratio is the maximum of the 2x padded
PSF over the diffraction-limited maximum.
"""
