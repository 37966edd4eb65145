// pedbench leaderboard page: column tabs, sorting, verdicts against a baseline, detail rows.
// Every number comes formatted from the embedded JSON (#board-data); nothing is fetched.
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("board-data").textContent);
  var table = document.getElementById("board");
  var state = { set: "", horizon: "", baseline: data.baseline || "" };
  var SYMBOLS = { "better": "✓ better", "worse": "✗ worse", "no difference": "= no difference",
                  "no verdict": "? no verdict", "not compared": "– not compared",
                  "baseline": "◆ baseline" };
  var CLASSES = { "better": "v-better", "worse": "v-worse", "no difference": "v-none",
                  "no verdict": "v-open", "not compared": "v-na", "baseline": "v-na" };

  function visible(column) {
    return (!state.set || column.set === state.set) &&
           (!state.horizon || column.horizon === state.horizon);
  }

  function columnTitle(column) {
    var set = data.sets.filter(function (s) { return s.name === column.set; })[0];
    var horizon = data.horizons.filter(function (h) { return h.key === column.horizon; })[0];
    return set.title + " " + horizon.label;
  }

  function applyColumns() {
    table.querySelectorAll("[data-col]").forEach(function (cell) {
      var c = cell.getAttribute("data-col");
      if (c === "name") { return; }
      cell.classList.toggle("off", !visible(data.columns[Number(c)]));
    });
    table.querySelectorAll('th[scope="colgroup"]').forEach(function (head) {
      var set = head.getAttribute("data-set");
      var shown = data.columns.filter(function (c) { return c.set === set && visible(c); });
      head.classList.toggle("off", shown.length === 0);
      if (shown.length) { head.colSpan = shown.length; }
    });
    refreshDetails();
  }

  function verdictOf(row, cell) {
    if (!state.baseline) { return null; }
    if (row.predictor === state.baseline) { return { outcome: "baseline" }; }
    return cell.against[state.baseline] || { outcome: "not compared" };
  }

  function cellData(tr, c) {
    var block = data.blocks[Number(tr.parentNode.getAttribute("data-block"))];
    var row = block.rows[Number(tr.getAttribute("data-row"))];
    return { block: block, row: row, cell: row.cells[c] };
  }

  function applyVerdicts() {
    table.querySelectorAll("tr.row").forEach(function (tr) {
      tr.querySelectorAll("td[data-col]").forEach(function (td) {
        var found = cellData(tr, Number(td.getAttribute("data-col")));
        var span = td.querySelector(".verdict");
        if (!found.cell || !span) { return; }
        var verdict = verdictOf(found.row, found.cell);
        span.textContent = verdict ? SYMBOLS[verdict.outcome] : "";
        span.className = "verdict" + (verdict ? " " + CLASSES[verdict.outcome] : "");
        var hover = td.getAttribute("data-hover") || td.title;
        td.setAttribute("data-hover", hover);
        td.title = hover + (verdict && verdict.summary ?
          "; against " + state.baseline + ": " + verdict.outcome + ", " + verdict.summary : "");
      });
    });
    refreshDetails();
  }

  function detailText(found, column) {
    var cell = found.cell;
    var parts = [cell.text];
    if (cell.interval) { parts.push("95 % interval [" + cell.interval[0] + ", " + cell.interval[1] + "]"); }
    parts.push(cell.seeds + (cell.seeds === 1 ? " seed" : " seeds"));
    if (cell.pedestrians !== null) { parts.push(cell.pedestrians + " pedestrians"); }
    if (cell.n !== null) { parts.push("n = " + cell.n); }
    var verdict = verdictOf(found.row, cell);
    if (verdict) {
      parts.push("against " + state.baseline + ": " + SYMBOLS[verdict.outcome] +
                 (verdict.summary ? " (" + verdict.summary + ")" : ""));
    }
    return parts.join("; ");
  }

  function fillDetail(tr) {
    var detail = tr.nextElementSibling;
    var list = document.createElement("dl");
    data.columns.forEach(function (column, c) {
      var found = cellData(tr, c);
      if (!found.cell || !visible(column)) { return; }
      var dt = document.createElement("dt");
      dt.textContent = found.block.metric + ", " + columnTitle(column);
      var dd = document.createElement("dd");
      dd.textContent = detailText(found, column);
      list.appendChild(dt);
      list.appendChild(dd);
    });
    var td = detail.firstElementChild;
    td.textContent = "";
    td.appendChild(list);
  }

  function refreshDetails() {
    table.querySelectorAll("tr.detail:not([hidden])").forEach(function (detail) {
      fillDetail(detail.previousElementSibling);
    });
  }

  function sortBy(key) {
    var head = table.querySelector('thead th[data-col="' + key + '"]');
    var ascending = head.getAttribute("aria-sort") !== "ascending";
    table.querySelectorAll("thead th[aria-sort]").forEach(function (th) {
      th.setAttribute("aria-sort", "none");
    });
    head.setAttribute("aria-sort", ascending ? "ascending" : "descending");
    table.querySelectorAll("tbody").forEach(function (tbody) {
      var rows = Array.prototype.slice.call(tbody.querySelectorAll("tr.row"));
      function keyOf(tr) {
        if (key === "name") { return tr.getAttribute("data-predictor"); }
        var value = tr.querySelector('td[data-col="' + key + '"]').getAttribute("data-value");
        return value === null || value === "" ? null : Number(value);
      }
      rows.sort(function (a, b) {
        var ka = keyOf(a), kb = keyOf(b);
        if (ka === null || kb === null) {  // rows without a value go last either way
          return (ka === null) - (kb === null) || nameOrder(a, b);
        }
        var order = ka < kb ? -1 : ka > kb ? 1 : 0;
        return (ascending ? order : -order) || nameOrder(a, b);
      });
      rows.forEach(function (tr) {
        var detail = tr.nextElementSibling;
        tbody.appendChild(tr);
        tbody.appendChild(detail);
      });
    });
  }

  function nameOrder(a, b) {
    var na = a.getAttribute("data-predictor"), nb = b.getAttribute("data-predictor");
    return na < nb ? -1 : na > nb ? 1 : 0;
  }

  function selectTab(tab) {
    var list = tab.parentNode;
    list.querySelectorAll('[role="tab"]').forEach(function (other) {
      var on = other === tab;
      other.setAttribute("aria-selected", on ? "true" : "false");
      other.tabIndex = on ? 0 : -1;
    });
    var kind = list.getAttribute("data-tabs");
    state[kind] = tab.getAttribute("data-" + kind);
    applyColumns();
  }

  document.querySelectorAll('[role="tablist"]').forEach(function (list) {
    var tabs = Array.prototype.slice.call(list.querySelectorAll('[role="tab"]'));
    tabs.forEach(function (tab, i) {
      tab.addEventListener("click", function () { selectTab(tab); });
      tab.addEventListener("keydown", function (event) {
        var next = { ArrowRight: i + 1, ArrowLeft: i - 1, Home: 0, End: tabs.length - 1 }[event.key];
        if (next === undefined) { return; }
        event.preventDefault();
        var target = tabs[(next + tabs.length) % tabs.length];
        target.focus();
        selectTab(target);
      });
    });
  });

  table.querySelectorAll("thead button[data-sort]").forEach(function (button) {
    button.addEventListener("click", function () { sortBy(button.getAttribute("data-sort")); });
  });

  table.querySelectorAll("button.more").forEach(function (button) {
    button.addEventListener("click", function () {
      var tr = button.closest("tr");
      var detail = tr.nextElementSibling;
      var open = detail.hidden;
      detail.hidden = !open;
      button.setAttribute("aria-expanded", open ? "true" : "false");
      if (open) { fillDetail(tr); }
    });
  });

  var select = document.getElementById("baseline");
  select.addEventListener("change", function () {
    state.baseline = select.value;
    applyVerdicts();
  });
  state.baseline = select.value;
  applyVerdicts();
})();
