// Sorting of every table.sortable by a click on a column header (best first, then reversed), and the track / privileged-information
// filters of the main table. No dependencies; works from file://.
"use strict";
(function () {
  function value(row, col) {
    var cell = row.cells[col];
    var v = cell.getAttribute("data-v");
    return v === null ? cell.textContent.trim() : v;
  }

  function sortTable(table, col) {
    var th = table.tHead.rows[0].cells[col];
    var numeric = th.getAttribute("data-type") === "num";
    // The first click sorts best first (data-best: "high" descending, "low" or none ascending); the next reverses.
    var state = th.getAttribute("aria-sort");
    var dir = state === "none" ? (th.getAttribute("data-best") === "high" ? -1 : 1) : (state === "ascending" ? -1 : 1);
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = value(a, col), y = value(b, col);
      if (x === "" || y === "") {  // rows without a value (unranked) stay last either way
        return (x === "" ? 1 : 0) - (y === "" ? 1 : 0) || a.getAttribute("data-i") - b.getAttribute("data-i");
      }
      var c = numeric ? parseFloat(x) - parseFloat(y) : x.localeCompare(y);
      return c * dir || a.getAttribute("data-i") - b.getAttribute("data-i");
    });
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (h) { h.setAttribute("aria-sort", "none"); });
    th.setAttribute("aria-sort", dir === 1 ? "ascending" : "descending");
    rows.forEach(function (r) { body.appendChild(r); });
  }

  Array.prototype.forEach.call(document.querySelectorAll("table.sortable"), function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, col) {
      th.addEventListener("click", function () { sortTable(table, col); });
    });
  });

  var track = document.getElementById("filter-track");
  var priv = document.getElementById("filter-priv");
  var shown = document.getElementById("shown");
  var board = document.querySelector("table.board");
  if (!track || !priv || !board) { return; }
  function filter() {
    var rows = board.tBodies[0].rows, n = 0;
    Array.prototype.forEach.call(rows, function (r) {
      var keep = (track.value === "all" || r.getAttribute("data-track") === track.value) &&
                 (priv.value === "all" || r.getAttribute("data-priv") === priv.value);
      r.hidden = !keep;
      n += keep ? 1 : 0;
    });
    shown.textContent = n + " of " + rows.length + " entries";
  }
  track.addEventListener("change", filter);
  priv.addEventListener("change", filter);
  filter();
})();
