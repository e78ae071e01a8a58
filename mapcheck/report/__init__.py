"""Reports: changes.geojson, intersections/<id>.geojson, summary.json and a self-contained report.html."""

from mapcheck.report.geojson import changes_feature_collection, intersection_feature_collections
from mapcheck.report.summary import ISSUE_CODES, summary_document
from mapcheck.report.writer import ReportInputs, write_report

__all__ = [
    "ISSUE_CODES",
    "ReportInputs",
    "changes_feature_collection",
    "intersection_feature_collections",
    "summary_document",
    "write_report",
]
