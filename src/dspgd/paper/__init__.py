"""The paper's experiments and the studies beyond it: their registry, figures, claims and
report (``dspgd paper``).

=====================  ==================================================================
module                 what
=====================  ==================================================================
``registry``           the built-in experiments and studies (``dspgd/configs/``)
``figures``            one figure per experiment: mean true Strehl with its spread
``report``             ``REPORT.md``: the paper's claims beside the measured numbers
``ranking``            methods ranked by the sensor frames they need (``beyond``)
``censored``           medians and bootstrap intervals of censored first-reach times
``scaling``            the scaling study: iterations to a Strehl level against N
=====================  ==================================================================
"""
