# paper-default with the stochastic 3GPP TR 36.777 LoS model instead of the
# radio map (Fig. 11's second curve).
name: paper-3gpp
description: "paper-default with LoS drawn from TR 36.777 eq. (2)"
channel: {mode: 3gpp}
buildings: {source: none}
