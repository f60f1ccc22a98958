"""The fault language of a campaign's arms, :mod:`quadmj.faultspec` (``quadmj fly --fault`` reads it too).

It lives below the campaign so that a single flight's CLI parses it without the campaign package; this module
keeps the names where the campaign has always offered them.
"""

from __future__ import annotations

from quadmj.faultspec import CAMPAIGN, FAULT_SYNTAX, FaultSpec, parse_fault, parse_faults

__all__ = ["FaultSpec", "FAULT_SYNTAX", "CAMPAIGN", "parse_fault", "parse_faults"]
