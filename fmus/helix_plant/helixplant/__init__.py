"""helixplant"""
