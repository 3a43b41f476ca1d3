"""The forward evidence band of the diagnosis: a drive's true current rebuilt from its voltage
predicting the band-passed motor position (``band``), and the two effects of the load beyond
the gear judged on it: the gear compliance (``flexibility``) and the play (``play``)."""
