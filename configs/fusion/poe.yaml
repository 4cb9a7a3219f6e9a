# Product of Gaussian experts with an N(0, I) prior expert; a missing modality is left out.
name: poe
