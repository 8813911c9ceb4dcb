"""The command line, ``tendon-finger <stage>`` or ``python -m pipeline <stage>``: one module per
group of stages; only this package touches argv."""
