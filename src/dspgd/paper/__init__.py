"""The paper's experiments and the studies beyond it: their registry, figures, claims and
report (``dspgd paper``).

=====================  ==================================================================
module                 what
=====================  ==================================================================
``registry``           the built-in experiments and studies (``dspgd/configs/``)
``figures``            one figure per experiment: mean true Strehl with its spread
``view``               summaries of a results file: mean curves, convergence, mirrors
``claims``             the paper's claims, each judged by its rule, with the way it fails
``report``             ``REPORT.md``: each experiment's numbers; for the built-in ones the
                       paper's claims beside them
``ranking``            methods ranked by the sensor frames they need (``beyond``)
``censored``           medians and bootstrap intervals of censored first-reach times
``scaling``            the scaling study: iterations to a Strehl level against N
=====================  ==================================================================
"""
