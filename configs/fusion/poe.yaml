# Product of Gaussian experts with an N(0, I) prior expert; a missing modality is left out.
name: poe
prior_precision: 1.0     # the prior expert's precision: 1 = the paper (MVAE's N(0, I) expert); 0 = none, so the
                         # fused mean is the experts' precision-weighted average (beyond the paper; see
                         # zoo/models/components/fusion.py for why it matters to z′)
