// cupflow_mumps.hpp: the sequential MUMPS driver both cupflow plugins use.
//
// cupflow_mumps.cpp wraps it as a FreeFEM sparse solver (set(A, solver = ...)); cupflow_yeoh.cpp
// drives it directly on the tangent it assembles, so the matrix exists once (its pattern and
// values) instead of in FreeFEM's hash matrix, the solver's copy and the assembly's array.
//
// The controls come as FreeFEM lparams / dparams (index, value) pairs.  Indices 1..60 are
// ICNTL(i), dparams 1..15 CNTL(j); six are cupflow's own: [0, 1] keep the analysis for the
// next matrix of the same pattern; [-1, s] MUMPS SYM for a half matrix (2 general symmetric,
// 1 LDL^T without pivoting, as FreeFEM's MUMPS_seq); [-2, v] MUMPS's statistics (v > 2);
// [-3, 1] single-precision factors (SMUMPS) with iterative refinement in double; [-4, k] at
// most k refinement steps (10); [-5, k] the block low-rank dropping tolerance CNTL(7) = 10^-k
// (a pair of integers, so that cupflow_yeoh, which takes lparams only, can be given it).

#ifndef CUPFLOW_MUMPS_HPP
#define CUPFLOW_MUMPS_HPP

#include <dlfcn.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <type_traits>
#include <utility>
#include <vector>

#include "mumps_seq/mpi.h"
#include "dmumps_c.h"
#include "smumps_c.h"

// Block low-rank factors group each large front's variables with SCOTCH's k-way partitioner
// (MUMPS's ana_lr.F, SEP_GROUPING).  Debian's MUMPS 5.5.1 builds that graph without calling
// SCOTCH_graphInit first, and SCOTCH 7 reads the uninitialised structure: the analysis crashed
// (signal 11, in _SCOTCHthreadContextNbr) on some runs of design1's production mesh and not on
// others.  Both plugins define the Fortran entry point MUMPS calls (MUMPS binds the one of the
// plugin that loaded it), which initialises the graph and then calls SCOTCH's own
// SCOTCHFGRAPHBUILD.  MUMPS's ordering reaches SCOTCH through its C interface, not through this
// entry point, and a caller that did initialise the graph loses nothing: it is still empty.
// Every argument is a Fortran reference, passed on as it is.
extern "C" void SCOTCHFGRAPHBUILD(void *graph, void *base, void *vertnbr, void *verttab, void *vendtab, void *velotab,
                                  void *vlbltab, void *edgenbr, void *edgetab, void *edlotab, int *revaptr) {
  typedef void (*Init)(void *, int *);
  typedef void (*Build)(void *, void *, void *, void *, void *, void *, void *, void *, void *, void *, int *);
  static Init init = reinterpret_cast< Init >(dlsym(RTLD_NEXT, "SCOTCHFGRAPHINIT"));
  static Build build = reinterpret_cast< Build >(dlsym(RTLD_NEXT, "SCOTCHFGRAPHBUILD"));
  if (!init || !build) {
    std::cout << "cupflow: SCOTCH's SCOTCHFGRAPHINIT or SCOTCHFGRAPHBUILD was not found" << std::endl;
    std::exit(1);
  }
  int status = 0;
  init(graph, &status);
  if (status != 0) {
    *revaptr = status;
    return;
  }
  build(graph, base, vertnbr, verttab, vendtab, velotab, vlbltab, edgenbr, edgetab, edlotab, revaptr);
}

namespace cupflow {

const int kJobInit = -1, kJobEnd = -2, kJobAnalyse = 1, kJobFactor = 2, kJobSolve = 3;
const int kCommWorld = -987654;
// single-precision refinement: stop below kRefineStop |b| (or when a step no longer halves the
// residual); a final residual above kRefineFail |b| is a stall
const double kRefineStop = 1e-12, kRefineFail = 1e-8;

inline void call(DMUMPS_STRUC_C *id) { dmumps_c(id); }
inline void call(SMUMPS_STRUC_C *id) { smumps_c(id); }

// Bad parameters are a broken script: say so and stop (FreeFEM would go on after an ErrorExec).
[[noreturn]] inline void refuse(const char *who, const char *why) {
  std::cout << who << ": " << why << std::endl;
  std::cerr << who << ": " << why << std::endl;
  std::exit(1);
}

// The controls a script passes (see the header comment).
struct Controls {
  std::vector< std::pair< int, long > > icntls;
  std::vector< std::pair< int, double > > cntls;
  bool reuse = false;
  bool single = false;
  int maxRefine = 10;
  int symmode = 2;
  long verb = 0;

  Controls( ) = default;
  Controls(const long *lp, long nl, const double *dp, long nd, long verbosity, const char *who) : verb(verbosity) {
    if (nl % 2 || nd % 2) refuse(who, "lparams and dparams are (index, value) pairs");
    for (long k = 0; k + 1 < nl; k += 2) {
      if (lp[k] == 0)
        reuse = lp[k + 1] != 0;
      else if (lp[k] == -1)
        symmode = lp[k + 1] == 1 ? 1 : 2;
      else if (lp[k] == -2)
        verb = lp[k + 1];
      else if (lp[k] == -3)
        single = lp[k + 1] != 0;
      else if (lp[k] == -4) {
        if (lp[k + 1] < 1 || lp[k + 1] > 100) refuse(who, "the refinement steps must be 1..100");
        maxRefine = int(lp[k + 1]);
      } else if (lp[k] == -5) {
        if (lp[k + 1] < 1 || lp[k + 1] > 16) refuse(who, "the low-rank tolerance's exponent must be 1..16");
        cntls.push_back(std::make_pair(7, std::pow(10., -double(lp[k + 1]))));
      } else if (lp[k] < 1 || lp[k] > 60)
        refuse(who, "an ICNTL index is out of 1..60");
      else
        icntls.push_back(std::make_pair(int(lp[k]), lp[k + 1]));
    }
    for (long k = 0; k + 1 < nd; k += 2) {
      if (dp[k] < 1 || dp[k] > 15) refuse(who, "a CNTL index is out of 1..15");
      cntls.push_back(std::make_pair(int(dp[k]), dp[k + 1]));
    }
  }
};

// One MUMPS instance (double, or single precision: SMUMPS) with its matrix's pattern in
// coordinate form (MUMPS keeps pointers to it; in double the values are the caller's array,
// read by the factorisation; in single a float copy, af).
template< class S >
struct InstanceT {
  S id;
  std::vector< int > irn, jcn;
  std::vector< float > af;
  bool analysed = false;

  explicit InstanceT(int sym) {
    std::memset(&id, 0, sizeof(id));
    id.job = kJobInit;
    id.par = 1;
    id.sym = sym;
    id.comm_fortran = kCommWorld;
    call(&id);
    // out-of-core files in the work folder (FreeFEM's cwd) unless MUMPS_OOC_TMPDIR says otherwise
    if (!std::getenv("MUMPS_OOC_TMPDIR")) std::strcpy(id.ooc_tmpdir, ".");
    std::strcpy(id.ooc_prefix, "cupflow_ooc_");
  }
  ~InstanceT( ) {
    id.job = kJobEnd;
    call(&id);
  }
  InstanceT(const InstanceT &) = delete;
  InstanceT &operator=(const InstanceT &) = delete;
  int &icntl(int i) { return id.icntl[i - 1]; }
  auto &cntl(int i) { return id.cntl[i - 1]; }
  bool same_pattern(const std::vector< int > &r, const std::vector< int > &c) const { return r == irn && c == jcn; }

  void controls(const Controls &c) {
    icntl(1) = 6;                        // errors, always (to the log)
    icntl(2) = -1;                       // diagnostics
    icntl(3) = c.verb > 2 ? 6 : -1;    // global information
    icntl(4) = c.verb > 2 ? 2 : 0;
    icntl(5) = 0;     // assembled matrix
    icntl(18) = 0;    // centralised
    for (auto &p : c.icntls) icntl(p.first) = int(p.second);
    for (auto &p : c.cntls) cntl(p.first) = p.second;
    // Low-rank factors are single precision only, where every solve is refined in double: a
    // double factorisation (of a solver without [-3, 1], or a stalled refinement's fallback) is
    // solved without refinement, so it stays exact.
    if (std::is_same< S, DMUMPS_STRUC_C >::value) icntl(35) = 0;
  }
  // INFO(1) < 0 is a failure: printed, and false
  bool ok(const char *who, const char *what) const {
    if (id.info[0] >= 0) return true;
    std::cout << who << ": " << what << " failed, INFO(1) = " << id.info[0] << ", INFO(2) = " << id.info[1]
              << std::endl;
    return false;
  }
  // the pattern (n unknowns, nnz entries, 1-based rows and columns) MUMPS reads
  void pattern(int n, long nnz, int *rows, int *cols) {
    id.n = n;
    id.nnz = nnz;
    id.irn = rows;
    id.jcn = cols;
  }
  bool analyse(const Controls &c, const char *who) {
    if (analysed) return true;
    controls(c);
    id.job = kJobAnalyse;
    call(&id);
    analysed = ok(who, "analysis");
    return analysed;
  }
  bool factor(const Controls &c, const char *who, bool single) {
    controls(c);
    id.job = kJobFactor;
    call(&id);
    if (!ok(who, "factorisation")) return false;
    if (c.verb > 1) {
      std::cout << who << ": factorised n = " << id.n << ", peak memory " << id.infog[21]
                << " MB (INFOG(22)), factor entries " << id.infog[28] << (single ? " (single)" : "");
      if (id.icntl[34] != 0)    // ICNTL(35): block low-rank factors
        std::cout << ", " << id.infog[34] << " after the low-rank compression (INFOG(35))";
      std::cout << std::endl;
    }
    return true;
  }
};
typedef InstanceT< DMUMPS_STRUC_C > Instance;
typedef InstanceT< SMUMPS_STRUC_C > SInstance;

inline void poison(double *x, long n) {
  for (long k = 0; k < n; ++k) x[k] = std::nan("");
}

// Double-precision solve in place: x holds b on entry (N right-hand sides of n).
inline bool solveDouble(Instance &in, double *x, int N, bool transpose, const char *who) {
  in.icntl(9) = !transpose;
  in.id.nrhs = N;
  in.id.lrhs = in.id.n;
  in.id.rhs = x;
  in.id.job = kJobSolve;
  call(&in.id);
  return in.ok(who, "solve");
}

// One solve with the single-precision factors, in place: rhs = S^-1 rhs (transposed as
// ICNTL(9) says); false when MUMPS's solve failed.
inline bool solveFloat(SInstance &in, float *rhs, int n, const char *who) {
  in.id.nrhs = 1;
  in.id.lrhs = n;
  in.id.rhs = rhs;
  in.id.job = kJobSolve;
  call(&in.id);
  return in.ok(who, "solve");
}

// One single-precision solve, no refinement: x = S^-1 b rounded through float (a
// preconditioner's application; the Krylov method around it works in double).
inline bool solveSingleOnce(SInstance &in, int n, const double *b, double *x, const char *who) {
  std::vector< float > rf(b, b + n);
  in.icntl(9) = 1;
  if (!solveFloat(in, rf.data( ), n, who)) return false;
  for (int i = 0; i < n; ++i) x[i] = double(rf[i]);
  return true;
}

// Single-precision factors, refinement in double: x = S^-1 b in float, then r = b - A x and
// x += S^-1 r until the residual is below kRefineStop |b| or stops halving.  mul(x, Ax) sets
// Ax = A x (transposed if asked).  Returns the final |r| / |b| (max norms; 0 for b = 0), or a
// negative value when MUMPS's solve failed.
template< class Mul >
double refine(SInstance &in, int n, const Mul &mul, double *x, const double *b, bool transpose, int maxRefine,
              long verb, const char *who) {
  in.icntl(9) = !transpose;
  std::vector< float > rf(n);
  std::vector< double > r(b, b + n), Ax(n);
  double nb = 0;
  for (int i = 0; i < n; ++i) nb = std::max(nb, std::fabs(b[i]));
  for (int i = 0; i < n; ++i) x[i] = 0.;
  if (nb == 0) return 0.;
  double best = nb;
  for (int it = 0; it < maxRefine; ++it) {
    for (int i = 0; i < n; ++i) rf[i] = float(r[i]);
    if (!solveFloat(in, rf.data( ), n, who)) return -1.;
    for (int i = 0; i < n; ++i) x[i] += double(rf[i]);
    mul(x, Ax.data( ));
    double nr = 0;
    for (int i = 0; i < n; ++i) {
      r[i] = b[i] - Ax[i];
      nr = std::max(nr, std::fabs(r[i]));
    }
    if (verb > 1) std::cout << who << ": refinement " << it << " |r|/|b| " << nr / nb << std::endl;
    if (nr > best) {    // the step made it worse: undo it
      for (int i = 0; i < n; ++i) x[i] -= double(rf[i]);
      break;
    }
    const bool stalled = nr > 0.5 * best;
    best = nr;
    if (nr <= kRefineStop * nb || stalled) break;
  }
  return best / nb;
}

// refine, and say so when it fell short: true when the residual is below kRefineFail |b|; false
// (printed: the caller factorises in double) after a stall or a failed solve
template< class Mul >
bool refined(SInstance &in, int n, const Mul &mul, double *x, const double *b, bool transpose, const Controls &c,
             const char *who) {
  const double rel = refine(in, n, mul, x, b, transpose, c.maxRefine, c.verb, who);
  if (rel >= 0 && rel <= kRefineFail) return true;
  if (rel < 0)
    std::cout << who << ": the single-precision solve failed: factorising in double" << std::endl;
  else
    std::cout << who << ": single-precision refinement stalled at |r|/|b| = " << rel << ": factorising in double"
              << std::endl;
  return false;
}

}    // namespace cupflow

#endif
