// SPDX-License-Identifier: BSD-3-Clause
#include "BoundaryEntry.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace tetracast
{

namespace
{
constexpr int LeafSize = 4;
constexpr int MaxDepth = 60;

constexpr int SahBins = 16;

struct BuildItem
{
  double Centroid[3];
  double Min[3], Max[3];
  std::int32_t Index;
};

double HalfArea(const double lo[3], const double hi[3])
{
  const double dx = hi[0] - lo[0], dy = hi[1] - lo[1], dz = hi[2] - lo[2];
  return dx * dy + dy * dz + dz * dx;
}

/// Binned surface-area heuristic (Wald, "On fast construction of SAH-based bounding volume
/// hierarchies", 2007): the split plane among SahBins - 1 per axis with the least expected
/// cost of the two children (area times triangle count). Returns false when no split beats a
/// leaf or every plane leaves one side empty.
bool SahSplit(const std::vector<BuildItem>& items, std::int32_t begin, std::int32_t end,
  const double cmin[3], const double cmax[3], int& axisOut, double& planeOut)
{
  double bestCost = std::numeric_limits<double>::infinity();
  for (int axis = 0; axis < 3; ++axis)
  {
    const double ext = cmax[axis] - cmin[axis];
    if (!(ext > 0.0))
    {
      continue;
    }
    const double scale = SahBins / ext;
    int count[SahBins] = { 0 };
    double lo[SahBins][3], hi[SahBins][3];
    for (int b = 0; b < SahBins; ++b)
    {
      for (int k = 0; k < 3; ++k)
      {
        lo[b][k] = std::numeric_limits<double>::infinity();
        hi[b][k] = -lo[b][k];
      }
    }
    for (std::int32_t i = begin; i < end; ++i)
    {
      const int b =
        std::min(SahBins - 1, static_cast<int>((items[i].Centroid[axis] - cmin[axis]) * scale));
      ++count[b];
      for (int k = 0; k < 3; ++k)
      {
        lo[b][k] = std::min(lo[b][k], items[i].Min[k]);
        hi[b][k] = std::max(hi[b][k], items[i].Max[k]);
      }
    }
    // Sweep from the right for the right-hand areas, then from the left.
    double rightArea[SahBins];
    int rightCount[SahBins];
    double rlo[3], rhi[3];
    for (int k = 0; k < 3; ++k)
    {
      rlo[k] = std::numeric_limits<double>::infinity();
      rhi[k] = -rlo[k];
    }
    int rc = 0;
    for (int b = SahBins - 1; b > 0; --b)
    {
      rc += count[b];
      for (int k = 0; k < 3; ++k)
      {
        rlo[k] = std::min(rlo[k], lo[b][k]);
        rhi[k] = std::max(rhi[k], hi[b][k]);
      }
      rightCount[b] = rc;
      rightArea[b] = rc > 0 ? HalfArea(rlo, rhi) : 0.0;
    }
    double llo[3], lhi[3];
    for (int k = 0; k < 3; ++k)
    {
      llo[k] = std::numeric_limits<double>::infinity();
      lhi[k] = -llo[k];
    }
    int lc = 0;
    for (int b = 0; b < SahBins - 1; ++b)
    {
      lc += count[b];
      for (int k = 0; k < 3; ++k)
      {
        llo[k] = std::min(llo[k], lo[b][k]);
        lhi[k] = std::max(lhi[k], hi[b][k]);
      }
      if (lc == 0 || rightCount[b + 1] == 0)
      {
        continue;
      }
      const double cost = HalfArea(llo, lhi) * lc + rightArea[b + 1] * rightCount[b + 1];
      if (cost < bestCost)
      {
        bestCost = cost;
        axisOut = axis;
        planeOut = cmin[axis] + (b + 1) / scale;
      }
    }
  }
  return std::isfinite(bestCost);
}
}

void BoundaryRay::Set(const double o[3], const double d[3])
{
  for (int k = 0; k < 3; ++k)
  {
    this->O[k] = o[k];
    this->D[k] = d[k];
    // Finite for every direction (also 0 and denormal components), so that the branch-free
    // slab test of BoundaryBVH::Next() never forms 0 * inf.
    const double inv = 1.0 / d[k];
    this->InvD[k] = std::isfinite(inv) ? inv : std::copysign(1e300, d[k]);
  }
  // Woop et al.: project along the dominant axis; swapping x and y for a negative dominant
  // component keeps the winding, so edge-function signs keep their meaning.
  const double ax = std::fabs(d[0]), ay = std::fabs(d[1]), az = std::fabs(d[2]);
  this->Kz = (ax >= ay && ax >= az) ? 0 : (ay >= az ? 1 : 2);
  this->Kx = (this->Kz + 1) % 3;
  this->Ky = (this->Kx + 1) % 3;
  if (d[this->Kz] < 0.0)
  {
    std::swap(this->Kx, this->Ky);
  }
  this->Sx = d[this->Kx] / d[this->Kz];
  this->Sy = d[this->Ky] / d[this->Kz];
  this->Sz = 1.0 / d[this->Kz];
}

void BoundaryBVH::Clear()
{
  this->Nodes.clear();
  this->Nodes.shrink_to_fit();
  this->Triangles.clear();
  this->Triangles.shrink_to_fit();
}

void BoundaryBVH::Build(std::vector<BoundaryTriangle>&& triangles, double diagonal)
{
  this->Clear();
  const std::size_t n = triangles.size();
  if (n == 0)
  {
    return;
  }
  // Boxes are padded so that the plane-based hit parameter, which may differ from the exact
  // one by rounding, never falls outside its box's slab interval.
  this->Pad = 1e-9 * diagonal + std::numeric_limits<double>::min();

  std::vector<BuildItem> items(n);
  for (std::size_t i = 0; i < n; ++i)
  {
    const double* p = triangles[i].P;
    for (int k = 0; k < 3; ++k)
    {
      items[i].Centroid[k] = (p[k] + p[3 + k] + p[6 + k]) / 3.0;
      items[i].Min[k] = std::min(p[k], std::min(p[3 + k], p[6 + k]));
      items[i].Max[k] = std::max(p[k], std::max(p[3 + k], p[6 + k]));
    }
    items[i].Index = static_cast<std::int32_t>(i);
  }

  this->Nodes.reserve(2 * n / LeafSize + 2);
  this->Nodes.push_back(Node());
  struct Task
  {
    std::int32_t Node, Begin, End, Depth;
  };
  std::vector<Task> stack;
  stack.push_back({ 0, 0, static_cast<std::int32_t>(n), 0 });
  std::vector<BoundaryTriangle> ordered;
  ordered.reserve(n);
  // Depth-first with the left child first, so leaf triangles come out in a deterministic order.
  while (!stack.empty())
  {
    Task task = stack.back();
    stack.pop_back();
    double cmin[3], cmax[3];
    for (int k = 0; k < 3; ++k)
    {
      cmin[k] = std::numeric_limits<double>::infinity();
      cmax[k] = -cmin[k];
    }
    Node node;
    for (int k = 0; k < 3; ++k)
    {
      node.Min[k] = std::numeric_limits<double>::infinity();
      node.Max[k] = -node.Min[k];
    }
    for (std::int32_t i = task.Begin; i < task.End; ++i)
    {
      const BoundaryTriangle& tri = triangles[items[i].Index];
      for (int k = 0; k < 3; ++k)
      {
        cmin[k] = std::min(cmin[k], items[i].Centroid[k]);
        cmax[k] = std::max(cmax[k], items[i].Centroid[k]);
        for (int v = 0; v < 3; ++v)
        {
          node.Min[k] = std::min(node.Min[k], tri.P[3 * v + k]);
          node.Max[k] = std::max(node.Max[k], tri.P[3 * v + k]);
        }
      }
    }
    for (int k = 0; k < 3; ++k)
    {
      node.Min[k] -= this->Pad;
      node.Max[k] += this->Pad;
    }
    const std::int32_t count = task.End - task.Begin;
    int axis = 0;
    for (int k = 1; k < 3; ++k)
    {
      if (cmax[k] - cmin[k] > cmax[axis] - cmin[axis])
      {
        axis = k;
      }
    }
    if (count <= LeafSize || task.Depth >= MaxDepth || !(cmax[axis] > cmin[axis]))
    {
      node.First = static_cast<std::int32_t>(ordered.size());
      node.Count = count;
      for (std::int32_t i = task.Begin; i < task.End; ++i)
      {
        ordered.push_back(triangles[items[i].Index]);
      }
      this->Nodes[task.Node] = node;
      continue;
    }
    std::int32_t mid = task.Begin + count / 2;
    int sahAxis = axis;
    double plane = 0.0;
    if (SahSplit(items, task.Begin, task.End, cmin, cmax, sahAxis, plane))
    {
      // Same binning as SahSplit(), so both sides are non-empty.
      const double scale = SahBins / (cmax[sahAxis] - cmin[sahAxis]);
      const int cut = static_cast<int>(std::lround((plane - cmin[sahAxis]) * scale));
      mid = static_cast<std::int32_t>(
        std::stable_partition(items.begin() + task.Begin, items.begin() + task.End,
          [&](const BuildItem& it)
          {
            return std::min(SahBins - 1,
                     static_cast<int>((it.Centroid[sahAxis] - cmin[sahAxis]) * scale)) < cut;
          }) -
        items.begin());
    }
    if (mid <= task.Begin || mid >= task.End)
    {
      mid = task.Begin + count / 2;
      std::nth_element(items.begin() + task.Begin,
        items.begin() + mid,
        items.begin() + task.End,
        [axis](const BuildItem& a, const BuildItem& b)
        {
          return a.Centroid[axis] < b.Centroid[axis] ||
            (a.Centroid[axis] == b.Centroid[axis] && a.Index < b.Index);
        });
    }
    node.First = static_cast<std::int32_t>(this->Nodes.size());
    node.Count = 0;
    this->Nodes[task.Node] = node;
    this->Nodes.push_back(Node());
    this->Nodes.push_back(Node());
    // Right pushed first so that the left subtree is emitted first.
    stack.push_back({ node.First + 1, mid, task.End, task.Depth + 1 });
    stack.push_back({ node.First, task.Begin, mid, task.Depth + 1 });
  }
  this->Triangles = std::move(ordered);
  triangles.clear();
}

std::size_t BoundaryBVH::GetMemoryBytes() const
{
  return this->Nodes.size() * sizeof(Node) + this->Triangles.size() * sizeof(BoundaryTriangle) +
    this->EdgeNeighbor.size() * sizeof(std::int32_t);
}

namespace
{
/// Where @a p lies against edge v (from vertex v to v + 1) of triangle @a P, in the plane with
/// normal @a n, by the edge normal m = n x e: the distance along m towards the triangle's inside
/// times |m| (negative: beyond the edge), and |m|.
inline void EdgeSide(const double n[3], const double* P, int v, const double p[3], double& in,
  double& len)
{
  const double* a = P + 3 * v;
  const double* b = P + 3 * ((v + 1) % 3);
  const double* c = P + 3 * ((v + 2) % 3);
  const double e[3] = { b[0] - a[0], b[1] - a[1], b[2] - a[2] };
  const double mx = n[1] * e[2] - n[2] * e[1];
  const double my = n[2] * e[0] - n[0] * e[2];
  const double mz = n[0] * e[1] - n[1] * e[0];
  const double side = mx * (c[0] - a[0]) + my * (c[1] - a[1]) + mz * (c[2] - a[2]);
  const double at = mx * (p[0] - a[0]) + my * (p[1] - a[1]) + mz * (p[2] - a[2]);
  len = std::sqrt(mx * mx + my * my + mz * mz);
  in = side >= 0.0 ? at : -at;
}
} // namespace

void BoundaryBVH::BuildAdjacency()
{
  struct EdgeRecord
  {
    std::int64_t A, B; // vertex ids, A < B
    std::int32_t Slot; // triangle * 3 + edge
  };
  const std::size_t n = this->Triangles.size();
  std::vector<EdgeRecord> edges;
  edges.reserve(3 * n);
  for (std::size_t i = 0; i < n; ++i)
  {
    const std::int64_t* id = this->Triangles[i].Ids;
    for (int v = 0; v < 3; ++v)
    {
      const std::int64_t a = id[v], b = id[(v + 1) % 3];
      edges.push_back({ std::min(a, b), std::max(a, b), static_cast<std::int32_t>(3 * i + v) });
    }
  }
  std::sort(edges.begin(), edges.end(),
    [](const EdgeRecord& x, const EdgeRecord& y)
    { return x.A < y.A || (x.A == y.A && (x.B < y.B || (x.B == y.B && x.Slot < y.Slot))); });
  this->EdgeNeighbor.assign(3 * n, -1);
  for (std::size_t i = 0; i < edges.size();)
  {
    std::size_t j = i + 1;
    while (j < edges.size() && edges[j].A == edges[i].A && edges[j].B == edges[i].B)
    {
      ++j;
    }
    if (j - i == 2)
    {
      this->EdgeNeighbor[edges[i].Slot] = edges[i + 1].Slot / 3;
      this->EdgeNeighbor[edges[i + 1].Slot] = edges[i].Slot / 3;
    }
    i = j;
  }
}

std::int32_t BoundaryBVH::WalkTo(const BoundaryRay& ray,
  std::int32_t start,
  const double p[3],
  double tMin,
  double tMax,
  const double* planes,
  int maxSteps,
  double& t,
  bool& entering) const
{
  if (this->EdgeNeighbor.size() != 3 * this->Triangles.size() || start < 0 ||
    static_cast<std::size_t>(start) >= this->Triangles.size())
  {
    return -1;
  }
  std::int32_t cur = start, prev = -1;
  for (int s = 0; s < maxSteps; ++s)
  {
    if (this->Hit(ray, cur, tMin, tMax, false, planes, t, entering))
    {
      return cur;
    }
    // In the triangle's plane: cross the edge that p lies farthest beyond (edge normals n x e,
    // as in Hit()). Off that plane (p on another face of the box): go to the neighbour whose
    // centroid is nearest to p. Never straight back.
    const BoundaryTriangle& tri = this->Triangles[cur];
    const double* pl = planes + TetRecordDoubles * static_cast<std::size_t>(tri.Owner >> 2);
    const int f = tri.Owner & 3;
    const double nrm[3] = { pl[f], pl[4 + f], pl[8 + f] };
    const double off = nrm[0] * p[0] + nrm[1] * p[1] + nrm[2] * p[2] - pl[12 + f];
    const bool inPlane = std::fabs(off) <= this->Pad;
    int best = -1;
    double worst = inPlane ? 0.0 : std::numeric_limits<double>::infinity();
    for (int v = 0; v < 3; ++v)
    {
      const std::int32_t nb = this->EdgeNeighbor[3 * static_cast<std::size_t>(cur) + v];
      if (nb < 0 || nb == prev)
      {
        continue;
      }
      if (inPlane)
      {
        double in, len;
        EdgeSide(nrm, tri.P, v, p, in, len);
        const double beyond = len > 0.0 ? -in / len : 0.0;
        if (beyond > worst)
        {
          worst = beyond;
          best = nb;
        }
      }
      else
      {
        const double* q = this->Triangles[nb].P;
        double dist = 0.0;
        for (int k = 0; k < 3; ++k)
        {
          const double c = (q[k] + q[3 + k] + q[6 + k]) / 3.0 - p[k];
          dist += c * c;
        }
        if (dist < worst)
        {
          worst = dist;
          best = nb;
        }
      }
    }
    if (best < 0)
    {
      return -1; // p lies in this triangle, but the hit test disagrees: let the hierarchy decide
    }
    prev = cur;
    cur = best;
  }
  return -1;
}

bool BoundaryBVH::Hit(const BoundaryRay& ray,
  std::int32_t i,
  double tMin,
  double tMax,
  bool allowExit,
  const double* planes,
  double& t,
  bool& entering) const
{
  const BoundaryTriangle& tri = this->Triangles[i];
  const double* pl = planes + TetRecordDoubles * static_cast<std::size_t>(tri.Owner >> 2);
  const int f = tri.Owner & 3;
  const double den = pl[f] * ray.D[0] + pl[4 + f] * ray.D[1] + pl[8 + f] * ray.D[2];
  if (den == 0.0 || (den > 0.0 && !allowExit))
  {
    return false;
  }
  const double num = pl[12 + f] - (pl[f] * ray.O[0] + pl[4 + f] * ray.O[1] + pl[8 + f] * ray.O[2]);
  t = num / den;
  // An infinite parameter (a face all but parallel to the ray) is no crossing, also when the
  // query is unbounded (TraceNextWalk's inside check).
  if (!(t >= tMin && t <= tMax) || !(t < std::numeric_limits<double>::infinity()))
  {
    return false;
  }
  // Watertight inside test in ray space; vertices are sorted by id, and each edge function
  // takes its lower-id vertex first, so shared edges give identical values.
  double x[3], y[3];
  for (int v = 0; v < 3; ++v)
  {
    const double ax = tri.P[3 * v + ray.Kx] - ray.O[ray.Kx];
    const double ay = tri.P[3 * v + ray.Ky] - ray.O[ray.Ky];
    const double az = tri.P[3 * v + ray.Kz] - ray.O[ray.Kz];
    x[v] = ax - ray.Sx * az;
    y[v] = ay - ray.Sy * az;
  }
  const double e01 = x[0] * y[1] - y[0] * x[1];
  const double e12 = x[1] * y[2] - y[1] * x[2];
  const double e20 = -(x[0] * y[2] - y[0] * x[2]);
  const bool neg = e01 < 0.0 || e12 < 0.0 || e20 < 0.0;
  const bool pos = e01 > 0.0 || e12 > 0.0 || e20 > 0.0;
  if ((neg && pos) || (!neg && !pos))
  {
    return false;
  }
  // The edge test and the plane parameter must describe the same point. For a ray that lies
  // (within rounding) in the triangle's plane, the projected triangle is a sliver whose edge
  // signs are rounding noise and t = num / den is arbitrary: the "hit" can be anywhere along
  // the line (found by the stability suite: a tetrahedron soup seen along the Kuhn diagonal
  // entered cells 1.5 cell sizes early). So the point at t must also lie in the triangle by a
  // test in the triangle's own plane (edge normals n x e), which does not depend on the ray
  // direction and holds for the faces of flat cells as well.
  const double p[3] = { ray.O[0] + t * ray.D[0], ray.O[1] + t * ray.D[1], ray.O[2] + t * ray.D[2] };
  const double n[3] = { pl[f], pl[4 + f], pl[8 + f] };
  for (int v = 0; v < 3; ++v)
  {
    double in, len;
    EdgeSide(n, tri.P, v, p, in, len);
    if (in < -this->Pad * len)
    {
      return false;
    }
  }
  entering = den < 0.0;
  return true;
}

std::int32_t BoundaryBVH::Next(const BoundaryRay& ray,
  double tMin,
  double tMax,
  const std::int32_t* exclude,
  int nExclude,
  bool allowExit,
  const double* planes,
  double& tHit,
  bool& entering) const
{
  if (this->Nodes.empty() || !(tMax >= tMin))
  {
    return -1;
  }
  std::int32_t best = -1;
  double bestT = tMax;
  // Slab test of a node's box against [tMin, bestT]; the entry parameter orders the children.
  // Branch-free: InvD is finite, so an axis the ray runs parallel to gives a huge interval of
  // the right sign (outside the slab: empty; inside: unbounded). The boxes are padded, so a
  // ray exactly on a box plane cannot hit the triangles inside.
  auto slab = [&](const Node& node, double& tn) -> bool
  {
    double lo = tMin, hi = bestT;
    for (int k = 0; k < 3; ++k)
    {
      const double a = (node.Min[k] - ray.O[k]) * ray.InvD[k];
      const double b = (node.Max[k] - ray.O[k]) * ray.InvD[k];
      lo = std::max(lo, std::min(a, b));
      hi = std::min(hi, std::max(a, b));
    }
    tn = lo;
    return lo <= hi;
  };
  // Nodes on the stack carry their entry parameter: a node is skipped on pop when the best hit
  // found meanwhile lies before it.
  std::int32_t stack[2 * MaxDepth + 8];
  double stackT[2 * MaxDepth + 8];
  int top = 0;
  double tRoot;
  if (slab(this->Nodes[0], tRoot))
  {
    stackT[top] = tRoot;
    stack[top++] = 0;
  }
  while (top > 0)
  {
    --top;
    if (stackT[top] > bestT)
    {
      continue;
    }
    const Node& node = this->Nodes[stack[top]];
    if (node.Count == 0)
    {
      // Nearer child on top of the stack: the first hits found bound the rest of the search
      // (rays crossing thousands of boundary faces, docs/STABILITY.md R5).
      double ta, tb;
#if defined(__SSE2__)
      // Both children's slab tests at once (lane 0: the first child), the same operations as
      // slab() in the same order: the same intervals, so the same traversal. The report's
      // refined CT head frame (500x500, 16/255): 1.2 % fewer instructions, the full stiff-aware
      // frame 0.7 % (callgrind).
      const Node& na = this->Nodes[node.First];
      const Node& nb = this->Nodes[node.First + 1];
      __m128d lo = _mm_set1_pd(tMin), hi = _mm_set1_pd(bestT);
      for (int k = 0; k < 3; ++k)
      {
        const __m128d o = _mm_set1_pd(ray.O[k]), inv = _mm_set1_pd(ray.InvD[k]);
        const __m128d a = _mm_mul_pd(_mm_sub_pd(_mm_set_pd(nb.Min[k], na.Min[k]), o), inv);
        const __m128d b = _mm_mul_pd(_mm_sub_pd(_mm_set_pd(nb.Max[k], na.Max[k]), o), inv);
        lo = _mm_max_pd(lo, _mm_min_pd(a, b));
        hi = _mm_min_pd(hi, _mm_max_pd(a, b));
      }
      const int in = _mm_movemask_pd(_mm_cmple_pd(lo, hi));
      const bool ha = (in & 1) != 0, hb = (in & 2) != 0;
      ta = _mm_cvtsd_f64(lo);
      tb = _mm_cvtsd_f64(_mm_unpackhi_pd(lo, lo));
#else
      const bool ha = slab(this->Nodes[node.First], ta);
      const bool hb = slab(this->Nodes[node.First + 1], tb);
#endif
      if (ha && hb)
      {
        const bool aFirst = ta <= tb;
        stackT[top] = aFirst ? tb : ta;
        stack[top++] = aFirst ? node.First + 1 : node.First;
        stackT[top] = aFirst ? ta : tb;
        stack[top++] = aFirst ? node.First : node.First + 1;
      }
      else if (ha || hb)
      {
        stackT[top] = ha ? ta : tb;
        stack[top++] = ha ? node.First : node.First + 1;
      }
      continue;
    }
    for (std::int32_t i = node.First; i < node.First + node.Count; ++i)
    {
      double t;
      bool enters;
      if (!this->Hit(ray, i, tMin, bestT, allowExit, planes, t, enters) ||
        (t == bestT && best >= 0 && i > best))
      {
        continue;
      }
      bool excluded = false;
      for (int e = 0; e < nExclude; ++e)
      {
        excluded = excluded || exclude[e] == i;
      }
      if (excluded)
      {
        continue;
      }
      best = i;
      bestT = t;
      entering = enters;
    }
  }
  tHit = bestT;
  return best;
}

} // namespace tetracast
