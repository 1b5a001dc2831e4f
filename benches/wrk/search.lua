-- Search load from outside the server's process (`wrk`, a Debian package):
-- each request posts the next of a folder's BVH files to a collection's
-- search, so the load mixes query lengths as real clients do (the Bandai
-- sample: 0.6 to 15.5 s clips).
--
--   MOTIONDB_WRK_CLIPS=../shared/data/bandai-sample \
--   wrk -t2 -c8 -d20s --latency -s benches/wrk/search.lua \
--       http://127.0.0.1:8080/collections/load/search
--
-- Each wrk thread walks the list from its own starting file.

local bodies = {}
local next_body = 1

function init(args)
  local dir = os.getenv("MOTIONDB_WRK_CLIPS") or "../shared/data/bandai-sample"
  local list = io.popen('find "' .. dir .. '" -name "*.bvh" | sort')
  for path in list:lines() do
    local f = assert(io.open(path, "rb"))
    bodies[#bodies + 1] = f:read("*a")
    f:close()
  end
  list:close()
  assert(#bodies > 0, "no .bvh files under " .. dir)
  -- Threads start at different places in the list.
  next_body = (id or 0) * 37 % #bodies + 1
end

function setup(thread)
  thread:set("id", setup_count or 0)
  setup_count = (setup_count or 0) + 1
end

function request()
  local body = bodies[next_body]
  next_body = next_body % #bodies + 1
  return wrk.format("POST", nil, {["Content-Type"] = "application/octet-stream"}, body)
end

function done(summary, latency, requests)
  io.write(string.format(
    "wrk: %d requests in %.1f s, %.1f per second, %d errors (status %d); " ..
    "latency p50 %.1f ms, p90 %.1f ms, p99 %.1f ms, max %.1f ms\n",
    summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6),
    summary.errors.status + summary.errors.connect + summary.errors.read +
      summary.errors.write + summary.errors.timeout,
    summary.errors.status,
    latency:percentile(50) / 1e3, latency:percentile(90) / 1e3,
    latency:percentile(99) / 1e3, latency.max / 1e3))
end
