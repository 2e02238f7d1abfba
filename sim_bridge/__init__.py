"""The pretend ship: MMG hull, rudder servo, wind/waves/current, and its links."""
